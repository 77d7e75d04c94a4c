"""Every recipe's options are typed (``recast_rl/recipes/schemas.py``): a value of the wrong type or out of its
range is refused up front, naming the field as the command line spells it, the value received and the
expected form, and nothing is written in the recipe's output directory. The default configs fit their schemas.

Each recipe runs its entry function in-process (``tests.support.recipes.run_recipe``); the schema is checked
before anything is read, loaded or simulated, so no store, checkpoint or simulator is needed."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from recast_rl.recipes.schemas import SCHEMAS, check_recipe_options
from tests.support.recipes import compose_recipe, run_recipe

#: recipe -> the overrides its required options need (``out_dir`` is added, under tmp_path)
REQUIRED: dict[str, list[str]] = {
    "train": ["data=nowhere/store"],
    "collect_demos": ["env=ButtonSequence"],
    "evaluate": ["envs=[PushCube]", "+policies.base=[nowhere/ckpt]"],
    "state_interventions": ["checkpoint=nowhere/ckpt", "+groups={A: a, B: b}"],
    "so101_rollout": ["checkpoint=nowhere/ckpt"],
    "demo": [],
}

#: (recipe, override(s) separated by spaces, the refusal's start: field=value is invalid: expected ...)
CASES: list[tuple[str, str, str]] = [
    # train: counts, rates, clip norms, enums, bools, nested recipe and eval fields
    ("train", "steps=1.5", "steps=1.5 is invalid: expected an int >= 1"),
    ("train", "batch_size=0", "batch_size=0 is invalid: expected an int >= 1"),
    ("train", "log_every=-2", "log_every=-2 is invalid: expected an int >= 1"),
    ("train", "seed=-1", "seed=-1 is invalid: expected an int >= 0"),
    ("train", "optim.lr=0", "optim.lr=0 is invalid: expected a finite float in (0, 1]"),
    ("train", "optim.lr=-1e-3", "optim.lr=-0.001 is invalid: expected a finite float in (0, 1]"),
    ("train", "optim.lr=nan", "optim.lr=nan is invalid: expected a finite float in (0, 1]"),
    ("train", "optim.lr=fast", "optim.lr='fast' is invalid: expected a finite float in (0, 1]"),
    ("train", "optim.lr=1e8", "optim.lr=100000000.0 is invalid: expected a finite float in (0, 1]"),
    ("train", "optim.grad_clip=-1", "optim.grad_clip=-1 is invalid: expected a finite float > 0"),
    ("train", "optim.grad_clip=0", "optim.grad_clip=0 is invalid: expected a finite float > 0"),
    ("train", "optim.grad_clip=inf", "optim.grad_clip=inf is invalid: expected a finite float > 0"),
    ("train", "optim.betas=[0.9,1.5]", "optim.betas=[0.9, 1.5] is invalid: expected a list of two floats in [0, 1)"),
    ("train", "optim.weight_decay=-0.1", "optim.weight_decay=-0.1 is invalid: expected a finite float >= 0"),
    ("train", "recipe.window=0", "recipe.window=0 is invalid: expected an int >= 1"),
    ("train", "recipe.replicas=2.5", "recipe.replicas=2.5 is invalid: expected an int >= 1"),
    ("train", "recipe.anchor=middle", "recipe.anchor='middle' is invalid: expected one of ['random', 'start', 'call']"),
    ("train", "recipe.write_source=oracle", "recipe.write_source='oracle' is invalid: expected one of"),
    ("train", "recipe.strict_length=maybe", "recipe.strict_length='maybe' is invalid: expected true or false"),
    ("train", "recipe.next_press_weight=-0.5", "recipe.next_press_weight=-0.5 is invalid: expected a finite float"),
    ("train", "recipe.burn_in=-1", "recipe.burn_in=-1 is invalid: expected an int >= 0"),
    ("train", "val_fraction=1.0", "val_fraction=1.0 is invalid: expected a finite float in [0, 1)"),
    ("train", "ema.decay=1.5", "ema.decay=1.5 is invalid: expected a finite float in [0, 1)"),
    ("train", "ema.warmup=no", "ema.warmup='no' is invalid: expected true or false"),
    ("train", "schedule.warmup_steps=ten", "schedule.warmup_steps='ten' is invalid: expected an int >= 0"),
    ("train", "schedule.min_lr_ratio=2", "schedule.min_lr_ratio=2 is invalid: expected a finite float in [0, 1]"),
    ("train", "memory_schedule.inner_lr_warmup_steps=-5",
     "memory_schedule.inner_lr_warmup_steps=-5 is invalid: expected an int >= 0"),
    # the encoder choice: its type, its config dataclass's fields, the backbone's path
    ("train", "+encoder.text_encoder=lstm", "text_encoder='lstm' is invalid: expected one of"),
    ("train", "+encoder.stem_width=3", "encoder=['stem_width'] is invalid: expected fields of the small encoder"),
    # the small encoder's sizes come from the data: "got multiple values for keyword argument 'cameras'" before
    ("train", "+encoder.cameras=[top]", "encoder.cameras=['top'] is invalid: expected no such setting for the small "
     "encoder: it is taken from the data's cameras"),
    ("train", "+encoder.proprio_dim=3", "encoder.proprio_dim=3 is invalid: expected no such setting for the small "
     "encoder: it is taken from the data's proprio width"),
    ("train", "++encoder.type=clip", "encoder.type='clip' is invalid: expected one of ('small', 'hf')"),
    ("train", "encoder=hf", "encoder.name_or_path='???' is invalid"),
    ("train", "encoder=hf encoder.name_or_path=nowhere/qwen encoder.dtype=float16",
     "encoder.dtype='float16' is invalid: expected one of ('float32', 'bfloat16')"),
    ("train", "encoder=hf encoder.name_or_path=./no/such/dir",
     "encoder.name_or_path='./no/such/dir': no such directory"),
    ("train", "encoder=hf encoder.name_or_path=nowhere/qwen encoder.train=half",
     "encoder.train='half' is invalid: expected one of ('none', 'all', 'lora')"),
    ("train", "policy=huge", "policy='huge' is invalid: expected one of ['paper', 'small', 'demo', 'tiny']"),
    ("train", "memory=big", "memory='big' is invalid: expected one of ['shared', 'layer_local', 'none']"),
    ("train", "balance=episode", "balance='episode' is invalid: expected one of ['none', 'task', 'group']"),
    ("train", "precision=fp16", "precision='fp16' is invalid: expected one of ['fp32', 'bf16']"),
    ("train", "logger=mlflow", "logger='mlflow' is invalid: expected one of"),
    ("train", "log_level=LOUD", "log_level='LOUD' is invalid: expected one of ['DEBUG', 'INFO'"),
    ("train", "resume=yes", "resume='yes' is invalid: expected true or false"),
    ("train", "compile_step=1", "compile_step=1 is invalid: expected true or false"),
    ("train", "chunk_size=0", "chunk_size=0 is invalid: expected an int >= 1 (H; null: the store's H) or null"),
    ("train", "threads=0", "threads=0 is invalid: expected an int >= 1"),
    ("train", "eval.every=-1", "eval.every=-1 is invalid: expected an int >= 0"),
    ("train", "eval.episodes=0", "eval.episodes=0 is invalid: expected an int >= 1"),
    ("train", "eval.tasks=ButtonSequence", "eval.tasks='ButtonSequence' is invalid: expected a list of env config"),
    ("train", "window_schedule=[[0,0]]", "window_schedule=[[0, 0]] is invalid: expected a list of [first_step, T]"),
    ("train", "policy_overrides=3", "policy_overrides=3 is invalid: expected a mapping of preset fields"),
    ("train", "+optim.momentum=0.9", "optim.momentum=0.9 is invalid: expected one of the options ['lr'"),
    ("train", "+stepz=3", "stepz=3 is invalid: expected one of the options ['env', 'data'"),
    # collect_demos
    ("collect_demos", "keep_failures=no", "keep_failures='no' is invalid: expected true or false"),
    ("collect_demos", "seed=-1", "seed=-1 is invalid: expected an int >= 0 (the first reset seed)"),
    ("collect_demos", "episodes=0", "episodes=0 is invalid: expected an int >= 1"),
    ("collect_demos", "episodes=2.5", "episodes=2.5 is invalid: expected an int >= 1"),
    ("collect_demos", "max_attempts=0", "max_attempts=0 is invalid: expected an int >= 1"),
    ("collect_demos", "obs_mode=depth", "obs_mode='depth' is invalid: expected one of ['state', 'rgb', 'rgb+state']"),
    ("collect_demos", "chunk_size=-8", "chunk_size=-8 is invalid: expected an int >= 1"),
    ("collect_demos", "+pad_to.task_state=0", "pad_to={'task_state': 0} is invalid: expected a mapping {field: width"),
    ("collect_demos", "threads=1.5", "threads=1.5 is invalid: expected an int >= 1"),
    # evaluate
    ("evaluate", "episodes=0", "episodes=0 is invalid: expected an int >= 1"),
    ("evaluate", "seed=-3", "seed=-3 is invalid: expected an int >= 0"),
    ("evaluate", "processes=-1", "processes=-1 is invalid: expected an int >= 0"),
    ("evaluate", "num_workers=1.5", "num_workers=1.5 is invalid: expected an int >= 0"),
    ("evaluate", "held_out=sometimes", "held_out='sometimes' is invalid: expected true or false"),
    ("evaluate", "probe=off", "probe='off' is invalid: expected true or false"),
    ("evaluate", "videos=-1", "videos=-1 is invalid: expected an int >= 0"),
    ("evaluate", "conditions=[full,similar_task]", "conditions=['full', 'similar_task'] is invalid: expected a "
     "non-empty list of ['full', 'reset_each_call']"),
    ("evaluate", "use_ema=2", "use_ema=2 is invalid: expected true or false"),
    # state_interventions
    ("state_interventions", "episodes=0", "episodes=0 is invalid: expected an int >= 1"),
    ("state_interventions", "source_seed=-1", "source_seed=-1 is invalid: expected an int >= 0"),
    ("state_interventions", "num_workers=-2", "num_workers=-2 is invalid: expected an int >= 0"),
    ("state_interventions", "use_ema=nope", "use_ema='nope' is invalid: expected true or false"),
    ("state_interventions", "processes=1.5", "processes=1.5 is invalid: expected an int >= 0"),
    # so101_rollout
    ("so101_rollout", "trials=0", "trials=0 is invalid: expected an int >= 1"),
    ("so101_rollout", "backend=ros", "backend='ros' is invalid: expected one of ['sim', 'lerobot']"),
    ("so101_rollout", "watchdog_s=0", "watchdog_s=0 is invalid: expected a finite float > 0 (seconds) or null"),
    ("so101_rollout", "watchdog_s=nan", "watchdog_s=nan is invalid: expected a finite float > 0"),
    ("so101_rollout", "max_episode_steps=-1", "max_episode_steps=-1 is invalid: expected an int >= 1"),
    ("so101_rollout", "max_relative_target=-10", "max_relative_target=-10 is invalid: expected a finite float > 0"),
    ("so101_rollout", "video=yes", "video='yes' is invalid: expected true or false"),
    ("so101_rollout", "torch_threads=0", "torch_threads=0 is invalid: expected an int >= 1"),
    # demo: the main job's own fields and its training sets' and arms' nested ones
    ("demo", "parallel_jobs=0", "parallel_jobs=0 is invalid: expected an int >= 1"),
    ("demo", "train_seed=-1", "train_seed=-1 is invalid: expected an int >= 0"),
    ("demo", "episodes=1.5", "episodes=1.5 is invalid: expected an int >= 1"),
    ("demo", "probe=maybe", "probe='maybe' is invalid: expected true or false"),
    ("demo", "policy=huge", "policy='huge' is invalid: expected one of"),
    ("demo", "arms.recast.memory=big", "arms.recast.memory='big' is invalid: expected one of ['shared'"),
    ("demo", "arms.recast.compile_step=no", "arms.recast.compile_step='no' is invalid: expected true or false"),
    ("demo", "training_sets.held_out.budgets.memory.steps=0",
     "training_sets.held_out.budgets.memory.steps=0 is invalid: expected an int >= 1"),
    ("demo", "training_sets.held_out.budgets.memory.lr=-1.0",
     "training_sets.held_out.budgets.memory.lr=-1.0 is invalid: expected a finite float > 0"),
    ("demo", "training_sets.held_out.demos_per_task=0",
     "training_sets.held_out.demos_per_task=0 is invalid: expected an int >= 1"),
    ("demo", "+arms.recast.window=8", "arms.recast.window=8 is invalid: expected one of the options ['memory'"),
]


def _out_dir(recipe: str, tmp_path: Path) -> Path:
    return tmp_path / f"{recipe}_out"


@pytest.mark.parametrize(("recipe", "override", "message"), CASES,
                         ids=[f"{recipe}:{override}" for recipe, override, _ in CASES])
def test_a_wrong_type_or_range_is_refused_naming_the_field_before_anything_is_written(recipe, override, message,
                                                                                      tmp_path):
    out = _out_dir(recipe, tmp_path)
    with pytest.raises(ValueError, match=re.escape(message)):
        run_recipe(recipe, [*REQUIRED[recipe], f"out_dir={out}", *_split(override)])
    assert not out.exists()


def _split(overrides: str) -> list[str]:
    """Space-separated overrides; a space inside braces or brackets belongs to its value."""
    parts, depth, current = [], 0, ""
    for char in overrides:
        depth += char in "{["
        depth -= char in "}]"
        if char == " " and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    return [*parts, current]


def test_every_recipe_has_cases_and_a_schema():
    assert set(SCHEMAS) == set(REQUIRED) == {recipe for recipe, _, _ in CASES}


@pytest.mark.parametrize("overrides", [[], ["budget=full"]], ids=["default", "budget-full"])
@pytest.mark.parametrize("recipe", sorted(SCHEMAS))
def test_the_default_configs_fit_their_schemas(recipe, overrides, tmp_path):
    """The YAML's defaults (required options given) pass; every YAML key is a schema field and back."""
    if overrides and recipe != "demo":
        pytest.skip("budget is the main job's group")
    cfg = compose_recipe(recipe, [*REQUIRED[recipe], f"out_dir={tmp_path}", *overrides])
    check_recipe_options(cfg, recipe)
    fields = {f.name for f in dataclasses.fields(SCHEMAS[recipe])}
    groups = {"env", "envs", "held_out_envs"}  # config-group nodes, present only when a group option is chosen
    assert set(cfg) - groups == fields - groups


def test_a_required_option_left_unset_is_named():
    cfg = compose_recipe("train", ["out_dir=somewhere"])
    with pytest.raises(ValueError, match=re.escape("data='???' is invalid: expected a demo store directory (a "
                                                   "required option: give data=...)")):
        check_recipe_options(cfg, "train")


def test_interpolations_are_checked_as_resolved():
    cfg = compose_recipe("train", ["data=x", "out_dir=y", "steps=${batch_size}"])
    check_recipe_options(cfg, "train")
    cfg = compose_recipe("train", ["data=x", "out_dir=y", "batch_size=0", "steps=${batch_size}"])
    with pytest.raises(ValueError, match=r"^batch_size=0 is invalid"):
        check_recipe_options(cfg, "train")
    assert OmegaConf.select(cfg, "steps") == 0
