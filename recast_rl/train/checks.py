"""The refusals a training config meets before anything is read or written, and the tasks and closed-loop
eval envs it names (docs/training.md)."""

from __future__ import annotations

import importlib.util
import logging

from omegaconf import DictConfig, ListConfig, OmegaConf

from recast_rl import keys
from recast_rl.cli.sweep import check_sweep_output
from recast_rl.core.validation import require
from recast_rl.data.demo_store import DemoStore
from recast_rl.data.schema import key_str
from recast_rl.envs.config import EnvConfig, load_env_config
from recast_rl.envs.config_groups import selected_env_config

logger = logging.getLogger(__name__)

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
    """Every refusal that needs no store and that the schema (each option's type and range,
    :func:`~recast_rl.recipes.schemas.check_recipe_options`, run first) cannot say: the logger's package,
    ``compile_step`` with the inner-lr warmup, the closed-loop eval envs, the sweep's out_dir (before anything
    is read or written)."""
    check_logger(cfg)
    check_compile_step(cfg)
    if cfg.eval.every:  # refused now, not at the first evaluation after config.yaml and logs exist
        eval_env_configs(cfg)  # the closed-loop eval envs, checked before anything is written
    check_sweep_output(cfg, "out_dir")  # -m: one out_dir per job


def check_compile_step(cfg: DictConfig) -> None:
    """``compile_step`` not combined with the inner-lr warmup (its step scale changes at every step, which
    would recompile the memory step every step)."""
    if cfg.compile_step and cfg.memory_schedule.inner_lr_warmup_steps:
        raise ValueError(f"compile_step=true with memory_schedule.inner_lr_warmup_steps="
                         f"{cfg.memory_schedule.inner_lr_warmup_steps}: expected 0 (the warmup changes the memory's "
                         "step scale at every step, which recompiles the compiled step); turn one of them off")


#: what each obs_mode gives a policy besides proprio: images, task_state
OBSERVED: dict[str, tuple[bool, bool]] = {"state": (False, True), "rgb": (True, False), "rgb+state": (True, True)}


def check_env_observations(cfg: DictConfig, store: DemoStore) -> None:
    """Refuse an env config (``env=NAME``, or ``eval.tasks`` with ``eval.every > 0``) whose ``obs_mode`` lacks an
    observation the store holds: the policy is sized from the store, so it could never run in that env (and
    ``env.obs_mode=rgb`` on a state store would train a state policy for an image env). An env that observes
    more than the store holds (images beside a state store) is logged: the policy reads only what the store
    has. Checked at start, even with ``eval.every=0``."""
    fields = {key_str(f.key) for f in store.schema}
    images = any(k.startswith(f"{keys.IMAGES}/") for k in fields)
    has = (images, keys.TASK_STATE in fields)
    fitting = [mode for mode, gives in OBSERVED.items() if all(g or not h for g, h in zip(gives, has, strict=True))]
    configs = eval_env_configs(cfg) if cfg.eval.every else {}
    env_cfg = eval_env_config(cfg)
    named = {**({"env": env_cfg} if env_cfg is not None else {}),
             **({f"eval.tasks[{n!r}]": c for n, c in configs.items()} if cfg.eval.tasks is not None else {})}
    held = f"{'images' if images else 'no images'} and {'a task_state' if has[1] else 'no task_state'}"
    for where, env in named.items():
        gives = OBSERVED[env.obs_mode]
        require(all(g or not h for g, h in zip(gives, has, strict=True)), f"{where}.obs_mode", env.obs_mode,
                f"{' or '.join(repr(m) for m in fitting)}: the demo store {store.path} holds {held} (the policy is "
                "sized from it, so the env must observe at least that)")
        if gives != has:
            logger.warning("%s.obs_mode=%r observes more than the demo store %s holds (%s): the policy is sized from "
                           "the store and reads only that", where, env.obs_mode, store.path, held)
