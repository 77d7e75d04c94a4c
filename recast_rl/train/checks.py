"""The refusals a training config meets before anything is read or written, and the tasks and closed-loop
eval envs it names (docs/training.md)."""

from __future__ import annotations

import importlib.util

from omegaconf import DictConfig, ListConfig, OmegaConf

from recast_rl.cli.sweep import check_sweep_output
from recast_rl.core.validation import is_count, is_positive_float, is_positive_int, require
from recast_rl.envs.config import EnvConfig, load_env_config
from recast_rl.envs.config_groups import selected_env_config

#: config entries that must be ints >= 1, checked before anything is read or written
POSITIVE_INTS: dict[str, str] = {
    "batch_size": "an int >= 1 (windows per optimiser step)",
    "val_batches": "an int >= 1 (validation batches of batch_size windows; val_fraction=0 disables validation)",
    "steps": "an int >= 1 (optimiser steps)",
    "log_every": "an int >= 1 (steps between train-loss logs)",
    "val_every": "an int >= 1 (steps between validations)",
    "checkpoint_every": "an int >= 1 (steps between last checkpoints)",
}


#: logger name -> the package it needs
LOGGERS = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb"}


def check_logger(cfg: DictConfig) -> None:
    """A known logger whose package is installed (checked before anything is written)."""
    if cfg.logger in (None, "", "none"):
        return
    if cfg.logger not in LOGGERS:
        raise ValueError(f"logger={cfg.logger!r} is invalid: expected one of {sorted(LOGGERS)} or null")
    package = LOGGERS[cfg.logger]
    if package is not None and importlib.util.find_spec(package) is None:
        raise ImportError(f"logger={cfg.logger} needs the {package!r} package, which is not installed; "
                          "install it or use logger=csv")


def eval_env_config(cfg: DictConfig) -> EnvConfig | None:
    """The env config ``env=NAME`` (and ``env.FIELD=VALUE``) composed, validated; None without ``env``."""
    return selected_env_config(cfg)


def eval_env_configs(cfg: DictConfig) -> dict[str, EnvConfig]:
    """The closed-loop eval envs ``{task: config}``: ``eval.tasks=[A,B]``, each ``envs/<name>.yaml`` with
    ``eval.task_fields`` on top; ``eval.tasks=null``, the ``env`` node (:func:`eval_env_config`). Refused
    when that names no env, and ``eval.task_fields`` without ``eval.tasks`` (never silently unused)."""
    if cfg.eval.tasks is None:
        require(not cfg.eval.task_fields, "eval.task_fields", OmegaConf.to_container(cfg.eval.task_fields),
                "{} with eval.tasks=null (it sets the fields of the eval.tasks envs; the env node's are "
                "env.FIELD=VALUE)")
        env_cfg = eval_env_config(cfg)
        require(env_cfg is not None, "eval.tasks", None,
                "env config names, e.g. eval.tasks=[ButtonSequence,ButtonCount], or env=NAME (eval.every > 0 "
                "rolls the policy out in them)")
        return {env_cfg.name: env_cfg}
    tasks = cfg.eval.tasks  # a str would be read letter by letter
    require(isinstance(tasks, ListConfig) and len(tasks) > 0, "eval.tasks", tasks,
            "a non-empty list of env config names, e.g. eval.tasks=[ButtonSequence,ButtonCount]")
    fields = OmegaConf.to_container(cfg.eval.task_fields, resolve=True)
    return {str(t): load_env_config(str(t), fields) for t in tasks}


def configured_tasks(cfg: DictConfig) -> dict[str, str] | None:
    if cfg.tasks is not None:
        return {str(k): str(v) for k, v in OmegaConf.to_container(cfg.tasks, resolve=True).items()}
    env_cfg = eval_env_config(cfg)  # checked here, before anything is written
    return {env_cfg.name: env_cfg.name} if env_cfg is not None else None


def check_config(cfg: DictConfig) -> None:
    """Every refusal that needs no store: precision, the positive ints, ``optim.betas``, the logger, the
    closed-loop eval envs, the sweep's out_dir (before anything is read or written)."""
    if cfg.precision not in ("fp32", "bf16"):
        raise ValueError(f"precision={cfg.precision!r} is invalid: expected 'fp32' or 'bf16'")
    for name, expected in POSITIVE_INTS.items():  # refused here, not deep in the buffer or at step val_every
        require(is_positive_int(OmegaConf.select(cfg, name)), name, OmegaConf.select(cfg, name), expected)
    betas = cfg.optim.betas  # a str or one float would become tuple("0.9") deep inside AdamW
    require(isinstance(betas, ListConfig) and len(betas) == 2
            and all(isinstance(b, float | int) and not isinstance(b, bool) and 0 <= b < 1 for b in betas),
            "optim.betas", OmegaConf.to_container(betas) if isinstance(betas, ListConfig) else betas,
            "a list of two floats in [0, 1), e.g. [0.9, 0.95]")
    check_optimiser_numbers(cfg)
    check_logger(cfg)
    check_compile_step(cfg)
    require(is_count(cfg.eval.every), "eval.every", cfg.eval.every, "an int >= 0 (steps between closed-loop "
            "evaluations; 0: off)")
    if cfg.eval.every:  # refused now, not at the first evaluation after config.yaml and logs exist
        require(is_positive_int(cfg.eval.episodes), "eval.episodes", cfg.eval.episodes,
                "an int >= 1 (episodes per task at each closed-loop evaluation) with eval.every > 0")
        require(is_count(cfg.eval.seed), "eval.seed", cfg.eval.seed, "an int >= 0 (the first evaluation scene seed)")
        eval_env_configs(cfg)  # the closed-loop eval envs, checked before anything is written
    check_sweep_output(cfg, "out_dir")  # -m: one out_dir per job


def check_optimiser_numbers(cfg: DictConfig) -> None:
    """Adam's lr finite and > 0, weight decay finite and >= 0, the clip norm > 0 or null (-1 clipped to
    gradient ascent and 0 zeroed every gradient, and both trained to the end)."""
    require(is_positive_float(cfg.optim.lr), "optim.lr", cfg.optim.lr, "a finite float > 0 (Adam's learning rate)")
    decay = cfg.optim.weight_decay
    require(decay == 0 or is_positive_float(decay), "optim.weight_decay", decay, "a finite float >= 0")
    clip = cfg.optim.grad_clip
    require(clip is None or is_positive_float(clip), "optim.grad_clip", clip,
            "a finite float > 0 (the largest global gradient norm) or null (no clipping)")


def check_compile_step(cfg: DictConfig) -> None:
    """``compile_step`` is a bool, and not combined with the inner-lr warmup (its step scale changes at
    every step, which would recompile the memory step every step)."""
    require(isinstance(cfg.compile_step, bool), "compile_step", cfg.compile_step, "true or false")
    if cfg.compile_step and cfg.memory_schedule.inner_lr_warmup_steps:
        raise ValueError(f"compile_step=true with memory_schedule.inner_lr_warmup_steps="
                         f"{cfg.memory_schedule.inner_lr_warmup_steps}: expected 0 (the warmup changes the memory's "
                         "step scale at every step, which recompiles the compiled step); turn one of them off")
