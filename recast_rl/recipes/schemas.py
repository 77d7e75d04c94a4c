"""The schema of every recipe's options: one dataclass per ``recipes/configs/<recipe>.yaml`` (a Hydra structured
config), registered in Hydra's ConfigStore as ``schema/<recipe>``, checked by :func:`check_recipe_options`.

The YAML files keep the defaults and their comments (the user-facing documentation of each option); a schema
gives each field its type and, through :mod:`recast_rl.cli.options`, its range (``MISSING`` defaults: the YAML
sets every value, so the schema adds no key to a composed config). Fields whose content is open (env config
nodes, ``*_overrides`` mappings, ``tasks``) are ``Any`` or ``dict[str, Any]``; the library validates their
content where it reads them (``EnvConfig``, the presets).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from recast_rl.cli.options import (
    check_options,
    count,
    described,
    list_of,
    non_negative_float,
    one_of,
    option,
    positive_float,
    positive_int,
    unit_interval,
)
from recast_rl.config import MEMORY_FLAVOURS, MEMORY_KINDS, PRESETS
from recast_rl.core.validation import is_count, is_positive_float, is_positive_int
from recast_rl.data.windows import ANCHORS
from recast_rl.envs.config import OBS_MODES
from recast_rl.evaluation.conditions import FULL, RESET_EACH_CALL
from recast_rl.model.backbone.factory import check_encoder_choice
from recast_rl.objectives import WRITE_SOURCES
from recast_rl.train.checks import LOGGERS
from recast_rl.train.setup import BALANCE_MODES

#: the ``logging`` levels a recipe's ``log_level`` takes
LOG_LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
#: the conditions evaluate.py and the main job run (the imported states are state_interventions.py's)
EVALUATED_CONDITIONS: tuple[str, ...] = (FULL, RESET_EACH_CALL)
#: SO-101 backends of so101_rollout.py (``recast_rl.envs.so101.env.BACKENDS``)
SO101_BACKENDS: tuple[str, ...] = ("sim", "lerobot")
THREADS = "torch intra-op threads; null: torch's default"


def _pairs(value: Any) -> bool:
    """``[[first_step, T], ...]``: pairs of an int >= 0 and an int >= 1."""
    return isinstance(value, list) and bool(value) and all(
        isinstance(p, list) and len(p) == 2 and is_count(p[0]) and is_positive_int(p[1]) for p in value)


def _betas(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 2 and all(
        isinstance(b, float | int) and not isinstance(b, bool) and 0 <= b < 1 for b in value)


def _widths(value: Any) -> bool:
    return isinstance(value, dict) and all(is_positive_int(v) for v in value.values())


def _relative_target(value: Any) -> bool:
    """None, a finite number > 0, or ``{joint: number > 0}``."""
    if isinstance(value, dict):
        return bool(value) and all(is_positive_float(v) for v in value.values())
    return value is None or is_positive_float(value)


# --- train.py -------------------------------------------------------------------------------------------
@dataclass
class RecipeOptions:
    """``recipe=paper|memory`` (recipes/configs/recipe/) and its fields ``recipe.FIELD=VALUE``."""

    name: str = option()
    window: int = positive_int("T, the calls of a training window")
    stride: int | None = positive_int("frames between a window's calls; null: H")
    anchor: str = one_of(ANCHORS, "where windows start")
    strict_length: bool = option()
    replicas: int = positive_int("R, noise draws per window")
    write_source: str = one_of(WRITE_SOURCES, "what the memory writes")
    burn_in: int = count("leading calls written to memory but not in the loss")
    write_repeats: int = positive_int("training writes applied 1 .. N times")
    next_press_weight: float = non_negative_float("the next-press loss's weight; 0: off")


@dataclass
class MemoryScheduleOptions:
    inner_lr_warmup_steps: int = count("steps of the memory's step-size ramp; 0: off")
    inner_lr_warmup_start: float = unit_interval("the ramp's first step scale", closed=True)


@dataclass
class OptimOptions:
    lr: float = option(check=lambda v: is_positive_float(v) and v <= 1,
                       expected="a finite float in (0, 1] (Adam's learning rate: a step moves each weight by about "
                       "lr, so more than 1 diverges at the first steps)")
    weight_decay: float = non_negative_float()
    betas: list[float] = option(check=_betas, expected="a list of two floats in [0, 1), e.g. [0.9, 0.95]")
    grad_clip: float | None = option(check=is_positive_float, expected="a finite float > 0 (the largest global "
                                     "gradient norm) or null (no clipping)")


@dataclass
class ScheduleOptions:
    warmup_steps: int = count("linear warmup steps")
    min_lr_ratio: float = unit_interval("the cosine's last lr over lr", closed=True)


@dataclass
class EmaOptions:
    decay: float = unit_interval("the EMA's decay")
    warmup: bool = option()


@dataclass
class EvalOptions:
    every: int = count("steps between closed-loop evaluations; 0: off")
    tasks: list[str] | None = described("a list of env config names, e.g. [ButtonSequence,ButtonCount]")
    task_fields: dict[str, Any] = described("a mapping of EnvConfig fields, e.g. {obs_mode: state}")
    episodes: int = positive_int("episodes per task at each closed-loop evaluation")
    seed: int = count("the first evaluation scene seed")


@dataclass
class TrainOptions:
    """recipes/configs/train.yaml."""

    env: Any = None
    data: str = described("a demo store directory")
    tasks: dict[str, Any] | None = described("a mapping {task name in the store: group}")
    val_fraction: float = unit_interval("held-out episodes per task; 0 disables validation")
    split_seed: int = count()
    balance: str = one_of(BALANCE_MODES)
    policy: str = one_of(PRESETS, "a policy preset")
    memory: str = one_of(MEMORY_KINDS)
    chunk_size: int | None = positive_int("H; null: the store's H")
    memory_flavour: str = one_of(tuple(MEMORY_FLAVOURS))
    policy_overrides: dict[str, Any] = described("a mapping of preset fields, e.g. {num_blocks: 2}")
    encoder: dict[str, Any] = option(check=check_encoder_choice, expected="an encoder choice {type: small | hf, "
                                     "...its config fields} (docs/backbone.md)")
    window_schedule: list[Any] | None = option(check=_pairs, expected="a list of [first_step, T] pairs of ints, "
                                               "e.g. [[0,2],[300,4]], or null")
    memory_schedule: MemoryScheduleOptions = option()
    recipe: RecipeOptions = option()
    batch_size: int = positive_int("windows per optimiser step")
    steps: int = positive_int("optimiser steps")
    optim: OptimOptions = option()
    schedule: ScheduleOptions = option()
    ema: EmaOptions = option()
    precision: str = one_of(("fp32", "bf16"))
    compile_step: bool = option()
    seed: int = count()
    device: str = described("a torch device, cpu or cuda")
    threads: int | None = positive_int(THREADS)
    find_unused_parameters: bool = option()
    out_dir: str = described("a run directory")
    resume: bool = option()
    log_every: int = positive_int("steps between train-loss logs")
    val_every: int = positive_int("steps between validations")
    val_batches: int = positive_int("validation batches of batch_size windows; val_fraction=0 disables validation")
    checkpoint_every: int = positive_int("steps between last checkpoints")
    logger: str | None = one_of((*LOGGERS, "none"), "a TorchRL logger")
    progress: bool = option()
    eval: EvalOptions = option()
    log_level: str = one_of(LOG_LEVELS, "a logging level")


# --- collect_demos.py -------------------------------------------------------------------------------------
@dataclass
class CollectDemosOptions:
    """recipes/configs/collect_demos.yaml."""

    env: Any = None
    envs: Any = None
    episodes: int = positive_int("stored episodes per env")
    out_dir: str = described("a store directory")
    chunk_size: int | None = positive_int("H; null: the env configs' chunk_size")
    obs_mode: str | None = one_of(OBS_MODES)
    keep_failures: bool = option()
    seed: int = count("the first reset seed")
    max_attempts: int | None = positive_int("episodes tried per env; null: 10 x episodes")
    pad_to: dict[str, Any] = option(check=_widths, expected="a mapping {field: width >= 1}, e.g. {task_state: 32}")
    expert: str | None = described("'module:Class'")
    threads: int | None = positive_int(THREADS)
    log_level: str = one_of(LOG_LEVELS, "a logging level")


# --- evaluate.py ------------------------------------------------------------------------------------------
@dataclass
class EvaluateOptions:
    """recipes/configs/evaluate.yaml."""

    envs: Any = None
    held_out_envs: Any = None
    policies: dict[str, Any] = described("a mapping {label: [checkpoint, ...]}")
    held_out: bool = option()
    episodes: int = positive_int("episodes per policy, condition and task")
    seed: int = count("the first scene seed")
    noise_seed: int = count()
    processes: int = count("evaluation processes; 0: this process")
    num_workers: int = count("simulator processes under each; 0: none")
    conditions: list[str] = list_of(EVALUATED_CONDITIONS, "e.g. [full, reset_each_call]")
    probe: bool = option()
    videos: int = count("mp4s per policy and task; 0: none")
    use_ema: bool = option()
    out_dir: str = option()
    title: str = option()
    threads: int | None = positive_int(THREADS)
    log_level: str = one_of(LOG_LEVELS, "a logging level")


# --- state_interventions.py -------------------------------------------------------------------------------
@dataclass
class StateInterventionsOptions:
    """recipes/configs/state_interventions.yaml."""

    envs: Any = None
    checkpoint: str = described("a checkpoint directory")
    groups: dict[str, Any] = described("a mapping {env config name: group}")
    sources: dict[str, Any] = described("a mapping {target: {similar_task: SOURCE, other_task: SOURCE}}")
    source_seed: int = count()
    episodes: int = positive_int("episodes per task and condition")
    seed: int = count("the first scene seed")
    noise_seed: int = count()
    processes: int = count("evaluation processes; 0: this process")
    num_workers: int = count("simulator processes; 0: none")
    use_ema: bool = option()
    out_dir: str = option()
    threads: int | None = positive_int(THREADS)
    log_level: str = one_of(LOG_LEVELS, "a logging level")


# --- so101_rollout.py -------------------------------------------------------------------------------------
@dataclass
class So101RolloutOptions:
    """recipes/configs/so101_rollout.yaml."""

    env: Any = None
    checkpoint: str = described("a checkpoint directory")
    use_ema: bool = option()
    device: str = described("a torch device, cpu or cuda")
    torch_threads: int | None = positive_int(THREADS)
    backend: str = one_of(SO101_BACKENDS)
    backend_kwargs: dict[str, Any] = described("a mapping of LeRobotBackend options")
    instruction: str = option()
    trials: int = positive_int()
    seed: int = count()
    max_episode_steps: int | None = positive_int("env steps per trial; null: the env config's")
    max_relative_target: Any = option(check=_relative_target, expected="a finite float > 0, a mapping "
                                      "{joint: float > 0} or null")
    joint_limits: dict[str, Any] | None = described("a mapping {joint: [lower, upper]}")
    watchdog_s: float | None = positive_float("seconds")
    out_dir: str = option()
    video: bool = option()
    video_camera: str | None = option()
    record_lerobot: bool = option()
    log_level: str = one_of(LOG_LEVELS, "a logging level")


# --- demo.py ----------------------------------------------------------------------------------------------
@dataclass
class BudgetOptions:
    """One recipe's budget in a training set of the main job."""

    steps: int = positive_int()
    windows: int = positive_int()
    lr: float | None = positive_float("Adam's learning rate for this recipe's arms", default=None)


@dataclass
class TrainingSetOptions:
    """One training set of the main job (``training_sets.<set>``)."""

    tasks: dict[str, Any] = described("a mapping {env config: group}")
    evaluate: dict[str, Any] | None = None
    privileged_arms: bool = False
    demos_per_task: int | None = positive_int("demos per task; null: the budget's demos_per_task", default=None)
    budgets: dict[str, BudgetOptions] | None = None


@dataclass
class ArmOptions:
    """One arm of the main job (``arms.<arm>``)."""

    memory: str = one_of(MEMORY_KINDS)
    recipe: str = described("a recipe of recipes/configs/recipe/")
    recipe_overrides: dict[str, Any] | None = None
    memory_flavour: str = one_of(tuple(MEMORY_FLAVOURS), default="paper")
    privileged: bool = False
    compile_step: bool = False


@dataclass
class DemoOptions:
    """recipes/configs/demo.yaml with its ``budget`` group (budget/small.yaml, budget/full.yaml)."""

    out_dir: str = option()
    training_sets: dict[str, TrainingSetOptions] = option()
    env_overrides: dict[str, Any] = described("a mapping of EnvConfig fields for every task")
    task_overrides: dict[str, Any] = described("a mapping {env config: EnvConfig fields}")
    policy: str = one_of(PRESETS, "a policy preset")
    encoder: dict[str, Any] = option(check=check_encoder_choice, expected="an encoder choice {type: small, "
                                     "...SmallEncoderConfig fields} for every arm")
    arms: dict[str, ArmOptions] = option()
    reset_arms: list[str] = option()
    balance: str = one_of(BALANCE_MODES)
    train_seed: int = count()
    train_overrides: list[str] = described("a list of train.py overrides")
    parallel_jobs: int = positive_int("stages at once")
    threads: int | None = positive_int(THREADS)
    eval_seed: int = count()
    processes: int = count("processes of each evaluation stage; 0: the stage's own")
    num_workers: int = count("simulator processes under each; 0: none")
    state_studies_processes: int = count()
    python: str | None = option()
    log_level: str = one_of(LOG_LEVELS, "a logging level")
    budget_name: str = option()
    demos_per_task: int = positive_int("demos per task")
    episodes: int = positive_int("evaluation episodes per policy, condition and task")
    conditions: list[str] = list_of(EVALUATED_CONDITIONS, "e.g. [full, reset_each_call]")
    state_studies: bool = option()
    probe: bool = option()
    videos: int = count("mp4s per policy and task; 0: none")


#: recipe name -> the schema of its config
SCHEMAS: dict[str, type] = {
    "train": TrainOptions,
    "collect_demos": CollectDemosOptions,
    "evaluate": EvaluateOptions,
    "state_interventions": StateInterventionsOptions,
    "so101_rollout": So101RolloutOptions,
    "demo": DemoOptions,
}
SCHEMA_GROUP = "schema"


def register_schemas() -> None:
    """Store every recipe's schema in Hydra's ConfigStore as ``schema/<recipe>`` (idempotent)."""
    store = ConfigStore.instance()
    for recipe, schema in SCHEMAS.items():
        store.store(group=SCHEMA_GROUP, name=recipe, node=schema)


def check_recipe_options(cfg: DictConfig, recipe: str) -> None:
    """Refuse a composed config of ``recipes/<recipe>.py`` whose options do not fit its schema, naming the field,
    the value and the expected form (before the recipe reads or writes anything)."""
    check_options(cfg, SCHEMAS[recipe])


register_schemas()  # at import, as Hydra's ConfigStore examples do: ``schema/<recipe>`` is there to compose
