"""recipes/evaluate.py, recipes/state_interventions.py and recipes/demo.py on real demos, real training
runs and real ManiSkill rollouts (tiny preset, a few steps: the numbers are not the point, the plumbing is)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from recast_rl.checkpoint import load_policy, read_checkpoint_metadata
from recast_rl.evaluation.metrics import EpisodeRecord
from recast_rl.evaluation.snapshot import load_fast_state
from tests.support.recipes import load_recipe, run_recipe

PAD = {"obs_mode": "state", "pad_to": "{task_state: 32}"}
TASKS = "{PushCube: manipulation, ButtonSequence-T1: sequence}"
TINY_TRAIN = ["policy=tiny", "steps=3", "batch_size=2", "val_fraction=0", "schedule.warmup_steps=1", "progress=false",
              "logger=null", "balance=group", f"++tasks={TASKS}"]


def _envs(*names: str, **fields: object) -> list[str]:
    """``envs=[A,B]`` and each env's ``PAD`` fields (state observations, task_state padded to 32) and ``fields``."""
    return [f"envs=[{','.join(names)}]", *(f"++envs.{name}.{field}={value}" for name in names
                                            for field, value in {**PAD, **fields}.items())]


@pytest.fixture(scope="session")
def two_task_store(tmp_path_factory) -> Path:
    """PushCube and ButtonSequence-T1 demos (state obs, task_state padded to 32) in one store."""
    from recast_rl.collection.demos import collect_demos
    from recast_rl.envs.config import load_env_config

    path = tmp_path_factory.mktemp("eval") / "store"
    configs = [load_env_config(name, {"obs_mode": "state"}) for name in ("PushCube", "ButtonSequence-T1")]
    collect_demos(path, configs, 2, pad_to={"task_state": 32}, durable=False)
    return path


@pytest.fixture(scope="session")
def checkpoints(two_task_store, tmp_path_factory) -> dict[str, Path]:
    """Tiny Matched Base and shared-memory checkpoints, 3 steps each."""
    out = {}
    for memory in ("none", "shared"):
        run_dir = tmp_path_factory.mktemp(f"run_{memory}")
        run_recipe("train", [f"data={two_task_store}", f"memory={memory}", f"out_dir={run_dir}", *TINY_TRAIN])
        out[memory] = run_dir / "checkpoints" / "last"
    return out


def test_evaluate_writes_the_table_records_and_videos(checkpoints, tmp_path, capsys):
    out = tmp_path / "eval"
    run_recipe("evaluate", [f"++policies={{base: [{checkpoints['none']}], recast: [{checkpoints['shared']}]}}",
                            *_envs("PushCube"), "episodes=2", "seed=500", "processes=0",
                            "conditions=[full,reset_each_call]", "videos=1", f"out_dir={out}"])
    records = [EpisodeRecord.from_dict(r) for r in json.loads((out / "episodes.json").read_text())]
    runs = sorted({(r.policy, r.condition) for r in records})
    assert runs == [("base", "full"), ("recast", "full"), ("recast", "reset_each_call")]  # base: full only
    for key in runs:
        assert [r.episode_seed for r in records if (r.policy, r.condition) == key] == [500, 501]
    assert all(r.drift for r in records if r.policy == "recast") and not any(r.drift for r in records
                                                                            if r.policy == "base")
    text = (out / "results.md").read_text()
    assert "| task | program | memoryless ceiling | base | recast |" in text
    assert "## Success, condition `reset_each_call`" in text
    assert text.split("\n")[0] == "# Evaluation" and text.strip() in capsys.readouterr().out
    for name in ("success.png", "drift.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / name).stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())["summaries"]
    assert {(s["policy"], s["condition"], s["task"], s["episodes"]) for s in summary} == {
        ("base", "full", "PushCube", 2), ("recast", "full", "PushCube", 2),
        ("recast", "reset_each_call", "PushCube", 2)}
    videos = sorted(p.name for p in (out / "videos").glob("*.mp4"))
    assert len(videos) == 2 and all("PushCube_ep500" in v for v in videos)


def test_reset_each_call_reads_w0_at_every_call(checkpoints, tmp_path):
    """Under reset_each_call every call's update starts from W_0, so the drift after each call is the
    size of one update from W_0; under full the state accumulates and later calls differ."""
    out = tmp_path / "eval"
    run_recipe("evaluate", [f"++policies={{recast: [{checkpoints['shared']}]}}", *_envs("ButtonSequence-T1"),
                            "episodes=1", "processes=0", "videos=0",
                            "conditions=[full,reset_each_call]", f"out_dir={out}"])
    records = {r["condition"]: r for r in json.loads((out / "episodes.json").read_text())}
    full, reset = records["full"]["drift"], records["reset_each_call"]["drift"]
    assert full[0] == pytest.approx(reset[0], rel=1e-5)  # the same first call: W_0, same scene and noise
    assert len(full) > 3 and abs(full[3] - full[0]) > 1e-3 * full[0]  # the state moved on
    spread = max(reset) - min(reset)
    assert spread < 0.5 * (max(full) - min(full))  # each reset call moves W_0 by one step only


def test_probe_reads_the_full_episodes_without_simulating_them_again(checkpoints, tmp_path, monkeypatch):
    """probe=true: the probe's trace is recorded while the suite runs the ``full`` episodes (one simulation
    per policy x condition x task, as without the probe), and the results show the probe."""
    from recast_rl.evaluation import shards

    runs, evaluate_episodes = [], shards.evaluate_episodes

    def counted(policy, cfg, **kwargs):  # the real evaluation, counted
        runs.append((kwargs["task"], kwargs["condition"], kwargs["trace"] is not None))
        return evaluate_episodes(policy, cfg, **kwargs)

    monkeypatch.setattr(shards, "evaluate_episodes", counted)  # processes=0: in this process
    out = tmp_path / "eval"
    overrides = [f"++policies={{recast: [{checkpoints['shared']}]}}", "episodes=2",
                 *_envs("ButtonSequence-T1", max_episode_steps=40), "processes=0",
                 "videos=0", "probe=true", f"out_dir={out}"]
    run_recipe("evaluate", [*overrides, "conditions=[full,reset_each_call]"])
    assert runs == [("ButtonSequence-T1", "full", True), ("ButtonSequence-T1", "reset_each_call", False)]
    probes = json.loads((out / "summary.json").read_text())["probes"]
    (probe,) = probes.values()
    assert probe["calls_train"] + probe["calls_test"] == 2 * 5  # the 2 full episodes' 5 calls each
    assert "## Linear probe of task progress from W_t" in (out / "results.md").read_text()
    with pytest.raises(ValueError, match=r"probe=true reads the calls of the 'full' episodes, but "
                                         r"conditions=\['reset_each_call'\]"):
        run_recipe("evaluate", [*overrides[:-1], f"out_dir={tmp_path / 'refused'}", "conditions=[reset_each_call]"])
    assert not (tmp_path / "refused").exists()


def test_held_out_refuses_trained_programs(checkpoints, tmp_path):
    with pytest.raises(ValueError, match="are in the training store"):
        run_recipe("evaluate", [f"++policies={{base: [{checkpoints['none']}]}}", *_envs("PushCube"), "episodes=1",
                                "processes=0", "held_out=true", "envs@held_out_envs=[ButtonSequence-T1]",
                                "++held_out_envs.ButtonSequence-T1.obs_mode=state", f"out_dir={tmp_path}"])


def test_held_out_programs_are_checked_against_the_store(checkpoints, two_task_store):
    evaluate = load_recipe("evaluate")
    from recast_rl.envs.config import load_env_config
    from recast_rl.evaluation.suite import PolicySpec, load_policies

    policies = load_policies([PolicySpec("base", (str(checkpoints["none"]),))])
    # ButtonSequence.yaml samples programs with T1-T3 excluded: none is in this store (T1 and PushCube only)
    evaluate.check_held_out(policies, {"ButtonSequence": load_env_config("ButtonSequence", {"obs_mode": "state"})})
    assert "press orange once, then blue twice" in evaluate.training_instructions(policies[0])


def test_state_interventions_import_the_source_state(checkpoints, tmp_path, capsys):
    out = tmp_path / "studies"
    run_recipe("state_interventions", [f"checkpoint={checkpoints['shared']}", f"++groups={TASKS}", "episodes=2",
                                       *_envs("PushCube", "ButtonSequence-T1"), "processes=0", "num_workers=0",
                                       f"out_dir={out}"])
    text = (out / "results.md").read_text()
    assert "| task | full | reset_each_call | other_task |" in text  # no similar task in a one-task group
    assert "(from ButtonSequence-T1)" in text and "(from PushCube)" in text
    records = json.loads((out / "episodes.json").read_text())
    assert {(r["task"], r["condition"]) for r in records} == {
        (t, c) for t in ("PushCube", "ButtonSequence-T1") for c in ("full", "reset_each_call", "other_task")}
    policy = load_policy(checkpoints["shared"])
    for task in ("PushCube", "ButtonSequence-T1"):
        snapshot = load_fast_state(out / "states" / task, policy=policy)
        assert snapshot.meta["source_task"] == task
        assert not torch.equal(snapshot.state["w1"], policy.memory.init_state["w1"].detach())  # it moved off W_0
    # the imported state is what the target's first call reads: its first update starts elsewhere than W_0
    first = {(r["task"], r["condition"]): r["drift"][0] for r in records if r["episode_seed"] == 100000}
    assert first["PushCube", "other_task"] != pytest.approx(first["PushCube", "full"], rel=1e-4)


def test_state_interventions_refuse_bad_sources(checkpoints, tmp_path):
    studies = load_recipe("state_interventions")
    groups = {"A": "g1", "B": "g1", "C": "g2"}
    assert studies.default_sources(groups) == {"A": {"similar_task": "B", "other_task": "C"},
                                               "B": {"similar_task": "A", "other_task": "C"},
                                               "C": {"similar_task": None, "other_task": "A"}}
    with pytest.raises(ValueError, match="must differ from the target"):
        studies.resolve_sources(groups, {"A": {"similar_task": "A"}})
    with pytest.raises(ValueError, match="needs the same group"):
        studies.resolve_sources(groups, {"A": {"similar_task": "C"}})
    with pytest.raises(ValueError, match="needs another group"):
        studies.resolve_sources(groups, {"A": {"other_task": "B"}})
    with pytest.raises(ValueError, match="Matched Base"):
        run_recipe("state_interventions", [f"checkpoint={checkpoints['none']}", f"++groups={TASKS}", "episodes=1",
                                           *_envs("PushCube", "ButtonSequence-T1"), f"out_dir={tmp_path}"])


def test_demo_budgets_are_per_recipe_and_checked():
    from omegaconf import OmegaConf

    demo = load_recipe("demo")
    cfg = OmegaConf.create({"training_sets": {"memory": {"budgets": {
        "paper": {"steps": 40, "windows": 32}, "memory": {"steps": 10, "windows": 0}}}}})
    assert demo.arm_budget(cfg, "memory", "paper") == demo.Budget(40, 32, None)
    with_lr = OmegaConf.create({"training_sets": {"memory": {"budgets": {"paper": {"steps": 10, "windows": 2,
                                                                                  "lr": 2e-3}}}}})
    assert demo.arm_budget(with_lr, "memory", "paper") == demo.Budget(10, 2, 2e-3)
    with pytest.raises(ValueError, match=r"budgets\.memory\.windows=0 is invalid: expected an int >= 1"):
        demo.arm_budget(cfg, "memory", "memory")
    with pytest.raises(ValueError, match="has no entry for recipe 'paper'"):
        demo.arm_budget(OmegaConf.create({"training_sets": {"memory": {"budgets": {}}}}), "memory", "paper")
    for lr, shown in (("2e-3", "'2e-3'"), (-1e-3, "-0.001"), (float("nan"), "nan")):
        bad = OmegaConf.create({"training_sets": {"memory": {"budgets": {"paper": {"steps": 1, "windows": 1,
                                                                                   "lr": lr}}}}})
        with pytest.raises(ValueError, match=rf"budgets\.paper\.lr={shown} is invalid: expected a finite float > 0"):
            demo.arm_budget(bad, "memory", "paper")
    typo = OmegaConf.create({"training_sets": {"memory": {"budgets": {"paper": {"steps": 1, "windows": 1,
                                                                                "learning_rate": 1e-3}}}}})
    with pytest.raises(ValueError, match=r"budgets\.paper=.* is invalid: expected only the fields"):
        demo.arm_budget(typo, "memory", "paper")


def test_demo_arms_pass_their_recipe_overrides_and_window_is_refused(tmp_path):
    """(``out_dir`` in tmp_path: a finished ``make demo`` in the checkout's runs/demo would skip the arms' jobs.)"""
    from omegaconf import OmegaConf

    from tests.support.recipes import compose_recipe

    demo = load_recipe("demo")
    cfg = compose_recipe("demo", [f"out_dir={tmp_path}"])
    # the main job's memory arms write from the noised actions; every arm trains with the next-press loss
    assert demo.recipe_overrides("recast", cfg.arms.recast) == {"write_source": "noised", "next_press_weight": 0.5}
    assert demo.recipe_overrides("matched_base", cfg.arms.matched_base) == {"next_press_weight": 0.5}
    _, job = demo.train_job(demo.Stages("python", Path(".")), cfg, "held_out", "recast", cfg.arms.recast, Path("store"))
    assert "recipe.write_source=noised" in job[2] and "policy=demo" in job[2]
    assert "compile_step=true" in job[2]  # the memory recipe's step through torch.compile; the paper arm eager
    # the budget's lr comes after train_overrides, so it is the one train.py uses
    lr_cfg = compose_recipe("demo", [f"out_dir={tmp_path}", "train_overrides=['optim.lr=5e-4']"])
    _, lr_job = demo.train_job(demo.Stages("python", Path(".")), lr_cfg, "held_out", "recast", lr_cfg.arms.recast,
                               Path("store"))
    memory_lr = lr_cfg.training_sets.held_out.budgets.memory.lr
    assert [a for a in lr_job[2] if a.startswith("optim.lr=")] == ["optim.lr=5e-4", f"optim.lr={memory_lr:g}"]
    full = compose_recipe("demo", [f"out_dir={tmp_path}", "budget=full"])  # the paper arm is demo-full's
    assert "recast_paper" not in cfg.arms
    _, paper_job = demo.train_job(demo.Stages("python", Path(".")), full, "memory", "recast_paper",
                                  full.arms.recast_paper, Path("store"))
    assert "compile_step=false" in paper_job[2]
    with pytest.raises(ValueError, match=r"arms\.recast\.recipe_overrides=\{'window': 4\} is invalid"):
        demo.recipe_overrides("recast", OmegaConf.create({"recipe_overrides": {"window": 4}}))


def test_the_memory_arm_script_trains_each_arm_as_the_main_job_does(tmp_path):
    """scripts/main_job_memory_arm.sh passes the main job's train.py overrides for ``recast`` and ``layer_local``
    (what a run names itself: store, steps, seed, out_dir, resume, and the script's progress=false, aside)."""
    import shlex

    from tests.support.recipes import compose_recipe

    demo = load_recipe("demo")
    cfg = compose_recipe("demo", [f"out_dir={tmp_path}"])
    script = (Path(__file__).resolve().parents[2] / "scripts" / "main_job_memory_arm.sh").read_text()
    start = script.index("python recipes/train.py")
    command = script[start:script.index('"$@"', start)].replace("\\\n", " ")
    per_run = ("data=", "steps=", "seed=", "out_dir=", "resume=", "memory=", "progress=")
    passed = [a for a in shlex.split(command)[2:] if not a.startswith(per_run)]
    for arm, memory in (("recast", "shared"), ("layer_local", "layer_local")):
        assert f"{arm}) memory={memory} ;;" in script
        _, job = demo.train_job(demo.Stages("python", Path(".")), cfg, "held_out", arm, cfg.arms[arm], Path("store"))
        assert f"memory={memory}" in job[2]
        assert sorted(passed) == sorted(a for a in job[2] if not a.startswith(per_run))


def test_demo_evaluates_each_policy_in_its_own_stage_after_its_arm():
    """One evaluate.py stage per policy and group: it waits for its own arm only, writes its own folder, and
    runs in its own process (processes=0) with the group's env and conditions."""
    from tests.support.recipes import compose_recipe

    demo = load_recipe("demo")
    cfg = compose_recipe("demo", [])
    runs = {arm: Path("runs") / arm for arm in cfg.arms}
    planned = demo.evaluations(cfg, "held_out", runs, Path("evaluations"))
    by_name = {e.job.name: e for e in planned}
    assert sorted(by_name) == sorted([*(f"evaluate held_out/{a} (plain)" for a in cfg.arms if a != "oracle"),
                                      "evaluate held_out/oracle_privileged (privileged)",
                                      "evaluate held_out/recast (reset)"])
    reset = by_name["evaluate held_out/recast (reset)"]
    assert reset.job.after == ("train held_out/recast",) and reset.folder == Path("evaluations/reset/recast")
    assert "conditions=[reset_each_call]" in reset.job.overrides and "videos=0" in reset.job.overrides
    oracle = by_name["evaluate held_out/oracle_privileged (privileged)"]
    assert oracle.job.after == ("train held_out/oracle",)
    assert "++policies={oracle_privileged: [runs/oracle/checkpoints/last]}" in oracle.job.overrides
    assert "++held_out_envs.ButtonSequence-T1.privileged_progress=true" in oracle.job.overrides
    assert "++envs.ButtonSequence.privileged_progress=true" in oracle.job.overrides
    assert not any("privileged_progress" in o for o in by_name["evaluate held_out/matched_base (plain)"].job.overrides)
    assert all("processes=0" in e.job.overrides for e in planned)
    assert len({e.folder for e in planned}) == len(planned)


def test_demo_passes_its_env_fields_the_hydra_way():
    """Every stage gets ``envs=[...]`` and ``++envs.NAME.FIELD=VALUE`` (the env config groups' spelling),
    the privileged arm's progress flag and per-task fields included;
    and the overrides compose into the env configs the stage will build."""
    from omegaconf import OmegaConf

    from recast_rl.envs.config_groups import composed_env_configs
    from tests.support.recipes import compose_recipe

    demo = load_recipe("demo")
    cfg = OmegaConf.create({"env_overrides": {"obs_mode": "state"},
                            "task_overrides": {"ButtonSequence-T2": {"pad_to": {"task_state": 32}}}})
    overrides = demo.overrides_for_envs(cfg, ["ButtonSequence-T1", "ButtonSequence-T2"], privileged=True)
    assert overrides == ["envs=[ButtonSequence-T1,ButtonSequence-T2]",
                         "++envs.ButtonSequence-T1.obs_mode=state", "++envs.ButtonSequence-T1.privileged_progress=true",
                         "++envs.ButtonSequence-T2.obs_mode=state", "++envs.ButtonSequence-T2.privileged_progress=true",
                         "++envs.ButtonSequence-T2.pad_to.task_state=32"]
    configs = composed_env_configs(compose_recipe("evaluate", overrides))
    assert {n: (c.obs_mode, c.privileged_progress, c.pad_to) for n, c in configs.items()} == {
        "ButtonSequence-T1": ("state", True, {}), "ButtonSequence-T2": ("state", True, {"task_state": 32})}


def test_demo_merges_a_mapping_field_of_every_task_with_one_tasks_own():
    """``env_overrides.task_kwargs`` and ``task_overrides[T1].task_kwargs`` both reach T1, key by key (as
    ``load_env_configs`` merges them for the merged table), and T1 keeps its own ``sequence``."""
    from omegaconf import OmegaConf

    from recast_rl.envs.config import load_env_configs
    from recast_rl.envs.config_groups import composed_env_configs
    from tests.support.recipes import compose_recipe

    demo = load_recipe("demo")
    env_fields = {"task_kwargs": {"program_in_state": False}}
    task_fields = {"ButtonSequence-T1": {"task_kwargs": {"robot_init_qpos_noise": 0.0}}}
    cfg = OmegaConf.create({"env_overrides": env_fields, "task_overrides": task_fields})
    composed = composed_env_configs(compose_recipe("evaluate", demo.overrides_for_envs(cfg, ["ButtonSequence-T1"])))
    expected = {"sequence": "T1", "program_in_state": False, "robot_init_qpos_noise": 0.0}
    assert composed["ButtonSequence-T1"].task_kwargs == expected
    assert load_env_configs(["ButtonSequence-T1"], env_fields, task_fields)["ButtonSequence-T1"].task_kwargs == expected


HELD_OUT_SET = {"tasks": {"ButtonSequence": "sequence"}, "demos_per_task": 7, "privileged_arms": True,
                "evaluate": {"ButtonSequence-T1": "sequence", "ButtonSequence": "sequence"},
                "budgets": {"memory": {"steps": 2, "windows": 1}, "paper": {"steps": 2, "windows": 1}}}


def held_out_demo_cfg(tmp_path, **spec):
    from omegaconf import OmegaConf

    from tests.support.recipes import compose_recipe

    cfg = compose_recipe("demo", [f"out_dir={tmp_path}"])
    OmegaConf.set_struct(cfg, False)
    cfg.training_sets = OmegaConf.create({"held_out": {**HELD_OUT_SET, **spec}})
    cfg.env_overrides = OmegaConf.create({"obs_mode": "state", "task_kwargs": {"program_in_state": False}})
    return cfg


def test_demo_evaluates_a_set_on_held_out_tasks_behind_the_held_out_check(tmp_path):
    """A set whose ``evaluate`` names tasks it does not train on: its stages evaluate those as evaluate.py's
    held-out envs (``held_out=true``: refused if their programs are in the set's store), its own tasks as
    ``envs``; the env fields compose into both, a mapping field added to the env config's own (T1 keeps its
    program); the results name them as evaluate.py does."""
    from recast_rl.envs.config_groups import composed_env_configs
    from tests.support.recipes import compose_recipe

    demo = load_recipe("demo")
    cfg = held_out_demo_cfg(tmp_path)
    assert demo.held_out_tasks(cfg, "held_out") == ["ButtonSequence-T1"]
    runs = {arm: Path("runs") / arm for arm in cfg.arms}
    planned = {e.job.name: e.job for e in demo.evaluations(cfg, "held_out", runs, Path("evaluations"))}
    oracle = planned["evaluate held_out/oracle_privileged (privileged)"].overrides
    assert "envs=[ButtonSequence]" in oracle and "held_out=true" in oracle
    assert "envs@held_out_envs=[ButtonSequence-T1]" in oracle
    assert "++held_out_envs.ButtonSequence-T1.privileged_progress=true" in oracle
    composed = compose_recipe("evaluate", [o for o in oracle if o.startswith(("envs", "++envs", "++held_out", "held"))])
    held = composed_env_configs(composed, "held_out_envs")["ButtonSequence-T1"]
    seen = composed_env_configs(composed)["ButtonSequence"]
    assert held.task_kwargs == {"sequence": "T1", "program_in_state": False} and held.privileged_progress
    assert held.obs_mode == seen.obs_mode == "state" and seen.task_kwargs["program_in_state"] is False
    assert demo.result_tasks(cfg) == {"ButtonSequence-T1 (held out)": "ButtonSequence-T1",
                                      "ButtonSequence": "ButtonSequence"}


def test_demo_gives_each_set_its_own_stores_and_demo_count(tmp_path):
    """A store per set (a set's held-out programs stay out of the other sets' stores, which the held-out check
    reads), collected with the set's ``demos_per_task``; the privileged store only where the set trains a
    privileged arm; the arms train from their set's store."""
    from omegaconf import OmegaConf

    demo = load_recipe("demo")
    cfg = held_out_demo_cfg(tmp_path)
    cfg.training_sets.seen = OmegaConf.create({"tasks": {"ButtonSequence-T1": "sequence"},
                                               "budgets": HELD_OUT_SET["budgets"]})
    targets = demo.stores(cfg)
    assert targets == {("held_out", False): tmp_path / "demos" / "held_out",
                       ("held_out", True): tmp_path / "demos_privileged" / "held_out",
                       ("seen", False): tmp_path / "demos" / "seen"}
    jobs = []
    stages = demo.Stages("python", tmp_path)
    stages.run_parallel = lambda batch, max_jobs: jobs.extend(batch)  # record the collect jobs, run nothing
    demo.collect(stages, cfg, targets)
    episodes = {job.name: [o for o in job.overrides if o.startswith(("episodes=", "envs="))] for job in jobs}
    assert episodes == {"collect demos held_out": ["envs=[ButtonSequence]", "episodes=7"],
                        "collect demos held_out (privileged)": ["envs=[ButtonSequence]", "episodes=7"],
                        "collect demos seen": ["envs=[ButtonSequence-T1]", f"episodes={cfg.demos_per_task}"]}
    _, train = demo.train_jobs(stages, cfg, targets)
    data = {job.name: next(o for o in job.overrides if o.startswith("data=")) for job in train}
    assert data["train held_out/oracle"] == f"data={tmp_path / 'demos_privileged' / 'held_out'}"
    assert data["train seen/recast"] == f"data={tmp_path / 'demos' / 'seen'}"
    assert "train seen/oracle" not in data


def test_demo_refuses_a_bad_evaluate_entry_or_a_task_evaluated_twice(tmp_path):
    from omegaconf import OmegaConf

    demo = load_recipe("demo")
    cfg = held_out_demo_cfg(tmp_path, evaluate={})
    with pytest.raises(ValueError, match=r"training_sets\.held_out\.evaluate=\{\} is invalid"):
        demo.evaluated_tasks(cfg, "held_out")
    cfg = held_out_demo_cfg(tmp_path, demos_per_task=0)
    with pytest.raises(ValueError, match=r"training_sets\.held_out\.demos_per_task=0 is invalid"):
        demo.demos_per_task(cfg, "held_out")
    cfg = held_out_demo_cfg(tmp_path)
    cfg.training_sets.other = OmegaConf.create({**HELD_OUT_SET, "evaluate": {"ButtonSequence-T1": "sequence"}})
    with pytest.raises(ValueError, match=r"'ButtonSequence-T1 \(held out\)' is evaluated by two training sets"):
        demo.result_tasks(cfg)


FAKE_STAGE = """import json, sys, time
name, seconds = sys.argv[1], float(sys.argv[2])
start = time.time()
time.sleep(seconds)
with open(sys.argv[3], "a") as log:
    log.write(json.dumps({"name": name, "start": start, "end": time.time()}) + "\\n")
"""


def test_demo_stages_start_when_their_inputs_are_done_and_fill_free_slots(tmp_path, monkeypatch):
    """``Stages.run_parallel``: a stage waits for the stages it comes ``after``; a ready stage takes a
    free slot at once, even while an earlier stage still runs (an evaluation overlapping the last
    arm's training); ``after`` names absent from the queue (finished by an earlier run) count as done;
    stages waiting on each other are refused. The queue blocks until a stage ends: it never sleeps."""
    demo = load_recipe("demo")
    monkeypatch.setattr(demo.time, "sleep", lambda seconds: pytest.fail(f"the stage queue polled (sleep {seconds})"))
    fake = tmp_path / "fake_python.py"
    fake.write_text(FAKE_STAGE)
    log = tmp_path / "log.jsonl"
    stages = demo.Stages(sys.executable, tmp_path)
    # an absolute recipe path runs as is: the fake stage sleeps, then logs its start and end
    job = lambda name, seconds, after=(): demo.Job(name, str(fake), [name, str(seconds), str(log)], after)  # noqa: E731
    stages.run_parallel([job("train long", 4.0), job("train short", 0.2),
                         job("evaluate short", 0.2, after=("train short", "train earlier run")),
                         job("evaluate long", 0.2, after=("train long",))], max_jobs=2)
    runs = {r["name"]: r for r in map(json.loads, log.read_text().splitlines())}
    assert runs["evaluate short"]["start"] >= runs["train short"]["end"]
    assert runs["evaluate short"]["end"] <= runs["train long"]["end"]  # it ran beside the long training
    assert runs["evaluate long"]["start"] >= runs["train long"]["end"]
    assert [t["stage"] for t in stages.times][-1] == "evaluate long"
    with pytest.raises(ValueError, match="wait for each other"):
        stages.run_parallel([job("a", 0, after=("b",)), job("b", 0, after=("a",))], max_jobs=2)


def test_a_failed_demo_stage_stops_the_running_ones_and_names_itself(tmp_path):
    demo = load_recipe("demo")
    fake = tmp_path / "fake_python.py"
    fake.write_text(FAKE_STAGE)
    failing = tmp_path / "failing.py"
    failing.write_text("import sys\nsys.exit(3)\n")
    stages = demo.Stages(sys.executable, tmp_path)
    start = time.perf_counter()
    with pytest.raises(subprocess.CalledProcessError) as err:
        stages.run_parallel([demo.Job("long", str(fake), ["long", "30", str(tmp_path / "log.jsonl")]),
                             demo.Job("broken", str(failing), [])], max_jobs=2)
    assert err.value.returncode == 3 and str(failing) in err.value.cmd
    assert time.perf_counter() - start < 20  # the 30 s stage was killed, not waited for
    assert not (tmp_path / "log.jsonl").exists()  # it never finished
    assert [t["stage"] for t in stages.times] == []


BUSY_STAGE = """import subprocess, sys, time
def spin(seconds):
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass
if sys.argv[1] == "child":
    spin(float(sys.argv[2]))
else:
    spin(float(sys.argv[1]))
    subprocess.run([sys.executable, __file__, "child", sys.argv[2]], check=True)  # a worker it waits for
"""


def test_demo_stages_record_the_cpu_time_of_the_stage_and_its_workers(tmp_path):
    """Each ran stage's CPU time (its own and its waited-for children's) goes into stage_times.yaml and the
    table; a sleeping stage uses almost none."""
    demo = load_recipe("demo")
    busy = tmp_path / "busy.py"
    busy.write_text(BUSY_STAGE)
    sleepy = tmp_path / "sleepy.py"
    sleepy.write_text(FAKE_STAGE)
    stages = demo.Stages(sys.executable, tmp_path)
    stages.run_parallel([demo.Job("busy", str(busy), ["0.4", "0.6"]),
                         demo.Job("sleepy", str(sleepy), ["sleepy", "1.0", str(tmp_path / "log.jsonl")])], max_jobs=2)
    cpu = {t["stage"]: t["cpu_seconds"] for t in yaml.safe_load((tmp_path / "stage_times.yaml").read_text())}
    assert cpu["busy"] >= 1.0  # 0.4 s itself + 0.6 s in its child
    assert cpu["sleepy"] < 0.9  # interpreter start-up only, not its 1 s of sleep
    assert "| stage | wall time | CPU time | status |" in stages.table(2.0)


@pytest.mark.slow
def test_demo_runs_end_to_end_and_resumes(tmp_path, capsys):
    """The main job with a tiny budget: every stage runs as its own process (two at once), the privileged
    arm in its own store and env, Full vs Reset for recast; then a rerun skips the finished arms and
    prints the same table."""
    out = tmp_path / "demo"
    overrides = [f"out_dir={out}", "~training_sets.held_out.evaluate",
                 "+training_sets.held_out.evaluate={ButtonSequence-T1: s, ButtonSequence: s}",
                 "training_sets.held_out.budgets={memory: {steps: 2, windows: 1}}", "policy=tiny",
                 "training_sets.held_out.demos_per_task=2", "episodes=2", "videos=1", "num_workers=0",
                 # eager steps: 2 steps cannot win back a compilation (tests/test_objectives.py checks compile_step)
                 *[f"arms.{arm}.compile_step=false" for arm in ("recast", "layer_local", "matched_base", "oracle")],
                 "train_overrides=['schedule.warmup_steps=1','val_fraction=0','progress=false']"]
    run_recipe("demo", overrides)
    first = capsys.readouterr().out
    header = next(line for line in first.splitlines() if line.startswith("| task |"))
    for arm in ("matched_base", "oracle_privileged", "recast", "layer_local"):
        assert f" {arm} |" in header
    assert "## Success, condition `reset_each_call`" in first
    assert "| ButtonSequence-T1 (held out) | press orange once, then blue twice | 10 |" in first
    arms = ("matched_base", "oracle", "recast", "layer_local")
    for arm in arms:
        meta = read_checkpoint_metadata(out / "runs" / "held_out" / arm / "checkpoints" / "last")
        assert meta["step"] == 2
        assert set(meta["extra"]["tasks"]) == {"ButtonSequence"}
    recast = read_checkpoint_metadata(out / "runs" / "held_out" / "recast" / "checkpoints" / "last")
    assert recast["policy_config"]["memory"]["inner_norm"] is True  # the fast flavour
    task_state = {p: read_checkpoint_metadata(out / "runs" / "held_out" / p / "checkpoints" / "last")
                  ["encoder"]["config"]["task_state_dim"] for p in ("matched_base", "oracle")}
    assert task_state["oracle"] == task_state["matched_base"] + 5 + 1  # + the progress one-hot and the returning bit
    records = json.loads((out / "results" / "episodes.json").read_text())
    by_condition = {c: sum(r["condition"] == c for r in records) for c in ("full", "reset_each_call")}
    assert by_condition == {"full": 4 * 2 * 2, "reset_each_call": 2 * 2}  # arms x tasks x episodes; Reset: recast
    assert {r["task"] for r in records} == {"ButtonSequence-T1 (held out)", "ButtonSequence"}
    assert len(list((out / "results" / "videos").glob("*.mp4"))) == 4 * 2
    assert "| train held_out/recast |" in first and "| total wall time" in first
    assert (out / "results" / "learning_curves_held_out.png").is_file() and "learning_curves_held_out.png" in first
    run_recipe("demo", overrides)
    second = capsys.readouterr().out
    assert second.count("skipped (finished at step 2)") == 4
    table = lambda text: text.split("## Details")[0].split("Command:")[1].split("\n", 1)[1]  # noqa: E731
    assert table(first) == table(second)


def test_demo_trains_the_arms_with_a_memory_first_longest_recipe_first(tmp_path):
    """Longest first, so the two slots finish close together: the memory arms' T=16 unrolls, then the paper
    recipe's T=4 one, then the memoryless arms (no write, no reads), config order among equals."""
    from tests.support.recipes import compose_recipe

    demo = load_recipe("demo")
    cfg = compose_recipe("demo", [f"out_dir={tmp_path}", "budget=full"])
    _, jobs = demo.train_jobs(demo.Stages("python", tmp_path), cfg, demo.stores(cfg))
    memory_set = [job.name for job in jobs if job.name.startswith("train memory/")]
    assert memory_set == [f"train memory/{arm}" for arm in
                          ("recast", "layer_local", "recast_paper", "matched_base", "oracle")]
