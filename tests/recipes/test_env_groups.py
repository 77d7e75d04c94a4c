"""The env configs as Hydra config groups (``env=NAME env.FIELD=VALUE``, ``envs=[A,B] envs.A.FIELD=VALUE``)
and each recipe's ``--help`` (docs/training.md, docs/envs.md)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import OmegaConf

from recast_rl.envs.config import available_env_configs, load_env_config
from recast_rl.envs.config_groups import composed_env_configs, selected_env_config
from recast_rl.train.checks import eval_env_configs
from tests.support.recipes import compose_recipe, load_recipe, run_recipe

ROOT = Path(__file__).resolve().parents[2]


def _help(recipe: str) -> str:
    done = subprocess.run([sys.executable, str(ROOT / "recipes" / f"{recipe}.py"), "--help"], cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_one_env_is_a_config_node_whose_fields_override_the_hydra_way():
    cfg = compose_recipe("train", ["data=x", "out_dir=y", "env=PushCube", "env.max_episode_steps=80"])
    env = selected_env_config(cfg)
    assert env == load_env_config("PushCube", {"max_episode_steps": 80})
    assert env.name == "PushCube" and OmegaConf.select(cfg, "env.task_id") == "PushCube-v1"
    assert selected_env_config(compose_recipe("train", ["data=x", "out_dir=y"])) is None  # env: null by default


def test_an_unknown_env_lists_the_available_ones():
    with pytest.raises(MissingConfigException, match=r"Could not find 'env/Nope'") as err:
        compose_recipe("train", ["data=x", "out_dir=y", "env=Nope"])
    assert all(name in str(err.value) for name in available_env_configs())


def test_env_fields_are_still_validated_by_env_config():
    cfg = compose_recipe("train", ["data=x", "out_dir=y", "env=PushCube", "env.max_episode_steps=0"])
    with pytest.raises(ValueError, match=r"EnvConfig\.max_episode_steps=0 is invalid: expected an int >= 1"):
        selected_env_config(cfg)
    cfg = compose_recipe("train", ["data=x", "out_dir=y", "env=PushCube", "+env.horizon=3"])
    with pytest.raises(ValueError, match=r"unknown EnvConfig fields \['horizon'\]"):
        selected_env_config(cfg)


def test_several_envs_are_a_list_of_the_group_each_at_its_name():
    cfg = compose_recipe("evaluate", ["envs=[PushCube,ButtonSequence-T1]", "envs.PushCube.max_episode_steps=80",
                                      "envs.ButtonSequence-T1.obs_mode=state"])
    tasks = load_recipe("evaluate").task_configs(cfg)
    assert list(tasks) == ["PushCube", "ButtonSequence-T1"]
    assert tasks["PushCube"] == load_env_config("PushCube", {"max_episode_steps": 80})
    assert tasks["ButtonSequence-T1"] == load_env_config("ButtonSequence-T1", {"obs_mode": "state"})
    held = load_recipe("evaluate").task_configs(cfg, held_out=True)  # default: envs@held_out_envs=[ButtonSequence]
    assert list(held) == ["ButtonSequence"]
    cfg = compose_recipe("evaluate", ["envs=[PushCube]", "envs@held_out_envs=[ButtonSequence-T2]"])
    assert list(load_recipe("evaluate").task_configs(cfg, held_out=True)) == ["ButtonSequence-T2"]


def test_no_env_is_refused_with_the_available_ones():
    with pytest.raises(ValueError, match=r"envs=\[\] is invalid: expected at least one env config, e\.g\. "
                                         r"envs=\[ButtonSequence-T1,PushCube\]; available: \['ButtonCount'"):
        composed_env_configs(compose_recipe("evaluate", []))


@pytest.mark.parametrize(("recipe", "override"), [
    ("evaluate", "tasks=[PushCube]"), ("evaluate", "held_out_tasks=[PushCube]"),
    ("evaluate", "env_overrides={obs_mode: state}"), ("state_interventions", "task_overrides={PushCube: {}}"),
    ("collect_demos", "env_overrides={obs_mode: state}"), ("collect_demos", "out=x"), ("so101_rollout", "out=x"),
    ("train", "eval.env_overrides={obs_mode: state}")])
def test_the_removed_spellings_are_refused_when_the_config_is_composed(recipe, override):
    """The side dicts and list names before the env config groups, and ``out=``, are gone (docs/training.md,
    "Removed options"): Hydra refuses to set them, naming the key."""
    key = override.split("=")[0]
    with pytest.raises(ConfigCompositionException, match=rf"Could not override '{key}'"):
        compose_recipe(recipe, [override])


def test_several_envs_in_the_one_env_group_are_refused_naming_the_envs_group():
    cfg = compose_recipe("collect_demos", ["env=[PushCube,PickCube]", "out_dir=x"])
    with pytest.raises(ValueError, match=r"env=\['PushCube', 'PickCube'\] is invalid: expected one env config name; "
                                         r"several envs are envs=\[PushCube,PickCube\] with envs\.NAME\.FIELD=VALUE"):
        load_recipe("collect_demos").make_env_configs(cfg)


def test_an_env_in_both_groups_or_lost_fields_are_refused():
    cfg = compose_recipe("collect_demos", ["env=[PushCube,PickCube]", "env.max_episode_steps=80", "out_dir=x"])
    with pytest.raises(ValueError, match=r"expected one env config name; several envs are envs=\[PushCube,PickCube\] "
                                         r"with envs\.NAME\.FIELD=VALUE"):
        load_recipe("collect_demos").make_env_configs(cfg)
    cfg = compose_recipe("collect_demos", ["env=PushCube", "envs=[PushCube]", "out_dir=x"])
    with pytest.raises(ValueError, match=r"env=\['PushCube'\] is invalid: expected env configs not also in envs"):
        load_recipe("collect_demos").make_env_configs(cfg)
    cfg = compose_recipe("state_interventions", ["checkpoint=c", "envs=[PushCube,PickCube]",
                                                 "+groups={PushCube: a, StackCube: b}"])
    with pytest.raises(ValueError, match=r"groups=\{'PushCube': 'a', 'StackCube': 'b'\} and envs=\['PushCube', "
                                         r"'PickCube'\] name different envs"):
        load_recipe("state_interventions").task_configs(cfg, {"PushCube": "a", "StackCube": "b"})


def test_collect_demos_takes_one_env_and_several():
    configs = load_recipe("collect_demos").make_env_configs(compose_recipe("collect_demos", [
        "env=PushCube", "env.max_episode_steps=80", "envs=[PickCube]", "envs.PickCube.chunk_size=4", "out_dir=x",
        "obs_mode=state"]))
    assert configs == [load_env_config("PushCube", {"max_episode_steps": 80, "obs_mode": "state"}),
                       load_env_config("PickCube", {"chunk_size": 4, "obs_mode": "state"})]


def test_train_eval_tasks_are_env_configs_by_name_with_the_task_fields():
    """``eval.tasks=[A,B]``: each env config by name with ``eval.task_fields``; null: the ``env`` node."""
    base = ["data=x", "out_dir=y", "env=PushCube", "env.max_episode_steps=80"]
    cfg = compose_recipe("train", [*base, "eval.tasks=[ButtonSequence,ButtonCount]",
                                   "+eval.task_fields.obs_mode=state"])
    assert eval_env_configs(cfg) == {name: load_env_config(name, {"obs_mode": "state"})
                                     for name in ("ButtonSequence", "ButtonCount")}
    assert eval_env_configs(compose_recipe("train", base)) == {
        "PushCube": load_env_config("PushCube", {"max_episode_steps": 80})}
    several = eval_env_configs(compose_recipe("train", [
        *base, "eval.tasks=[ButtonCount]", "+eval.task_fields.obs_mode=state",
        "+eval.task_fields.max_episode_steps=40"]))
    assert several == {"ButtonCount": load_env_config("ButtonCount", {"obs_mode": "state", "max_episode_steps": 40})}


def test_train_refuses_a_bad_eval_task_before_anything_is_written(tmp_path):
    base = ["data=x", "out_dir=y"]
    with pytest.raises(FileNotFoundError, match=r"env config 'Nope' not found at .*Nope\.yaml; available: "
                                                r"\['ButtonCount'"):
        eval_env_configs(compose_recipe("train", [*base, "eval.tasks=[ButtonCount,Nope]"]))
    with pytest.raises(ValueError, match=r"eval\.tasks='ButtonCount' is invalid: expected a non-empty list of env "
                                         r"config names, e\.g\. eval\.tasks=\[ButtonSequence,ButtonCount\]"):
        eval_env_configs(compose_recipe("train", [*base, "eval.tasks=ButtonCount"]))  # not letter by letter
    with pytest.raises(ValueError, match=r"eval\.tasks=None is invalid: expected env config names.*or env=NAME"):
        eval_env_configs(compose_recipe("train", base))  # neither eval.tasks nor env
    with pytest.raises(ValueError, match=r"eval\.task_fields=\{'obs_mode': 'state'\} is invalid: expected \{\} with "
                                         r"eval\.tasks=null .*env\.FIELD=VALUE"):
        eval_env_configs(compose_recipe("train", [*base, "env=PushCube", "+eval.task_fields.obs_mode=state"]))
    with pytest.raises(FileNotFoundError, match=r"env config 'Nope' not found"):  # at launch: no store read yet
        run_recipe("train", [f"data={tmp_path / 'store'}", f"out_dir={tmp_path / 'run'}", "eval.every=2",
                             "eval.tasks=[Nope]"])
    assert not (tmp_path / "run").exists()


def test_train_help_shows_the_recipe_its_options_and_the_env_configs():
    text = _help("train")
    assert text.startswith("train: Train a RecastVLA policy")  # the docstring
    assert "data: ???              # demo store directory (recipes/collect_demos.py)" in text  # options + comments
    assert "hydra:" not in text and "override hydra/job_logging" not in text
    groups = text.split("== Config groups ==")[1]
    assert ", ".join(available_env_configs()) in groups and "memory, paper" in groups and "decision" not in groups
    assert "budget" not in text  # the demo's group is not train's


@pytest.mark.parametrize(("recipe", "own", "others"), [
    ("collect_demos", ["env (", "envs ("], ["recipe (", "budget ("]),
    ("evaluate", ["envs (", "envs@held_out_envs ("], ["recipe (", "budget ("]),
    ("demo", ["budget ("], ["recipe (", "env ("]),
])
def test_each_recipe_help_lists_its_own_config_groups(recipe, own, others):
    groups = _help(recipe).split("== Config groups ==")[1]
    assert all(g in groups for g in own) and not any(g in groups for g in others)
