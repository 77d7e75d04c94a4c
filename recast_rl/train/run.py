"""``run_training(cfg)``: one training run from its config, the one entry ``recipes/train.py`` calls.

The steps, top-down: checks, process and run dir, seed, data, policy and EMA, the recipe's
:class:`~recast_rl.train.spec.RecipeSpec` (built once: every window buffer and loss is made from it),
window buffers, loss, optimiser, resume, loop (:func:`~recast_rl.train.loop.train_loop`), final log.
Validation uses the EMA weights on held-out episodes with fixed windows and noise; ``checkpoints/last``
is written every ``checkpoint_every`` steps and at the end, ``checkpoints/best`` at each validation
improvement (docs/training.md).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import DictConfig, OmegaConf
from torch.nn.parallel import DistributedDataParallel

from recast_rl.core.lock import DirectoryLock
from recast_rl.core.threads import set_threads
from recast_rl.data import DemoStore
from recast_rl.envs.tasks.programs import NEXT_PRESS_CLASSES
from recast_rl.model.backbone.hf_config import check_dtype_on_device
from recast_rl.recipes.schemas import check_recipe_options
from recast_rl.train.checks import check_config, check_env_observations, configured_tasks
from recast_rl.train.distributed import DistInfo, init_distributed
from recast_rl.train.loop import Training, finish, train_loop
from recast_rl.train.optim import make_ema, make_optimizer, make_scheduler
from recast_rl.train.resume import Progress, check_resumed_store, check_run_dir, resume_progress
from recast_rl.train.run_dir import RunDir
from recast_rl.train.schedules import InnerLrWarmup, WindowSchedule
from recast_rl.train.setup import (
    check_window_fits,
    episode_groups,
    freeze_unused_parameters,
    install_normalization,
    policy_for_store,
    resolve_tasks,
    task_episodes,
)
from recast_rl.train.spec import RecipeSpec, trains_next_press
from recast_rl.train.validator import Validator

if TYPE_CHECKING:
    from torch.optim.lr_scheduler import LRScheduler
    from torchrl.record.loggers import Logger

    from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)


def run_training(cfg: DictConfig) -> None:
    """Train a policy on a demo store as the config ``recipes/configs/train.yaml`` composes it.

    Checks, data, policy, windows and loss, optimiser, resume, loop (the module docstring); the run's
    files land in ``cfg.out_dir`` (``config.yaml``, ``checkpoints/``, ``logs/``, ``curves.png``).

    Examples:
        >>> from hydra import compose, initialize_config_dir  # doctest: +SKIP
        >>> from recast_rl.train import run_training  # doctest: +SKIP
        >>> with initialize_config_dir(config_dir="/abs/path/recipes/configs", version_base=None):  # doctest: +SKIP
        ...     cfg = compose("train", overrides=["data=demos/buttons", "policy=tiny", "out_dir=outputs/runs/t"])
        >>> run_training(cfg)  # doctest: +SKIP
    """
    check_recipe_options(cfg, "train")  # every option's type and range (recast_rl/recipes/schemas.py)
    check_config(cfg)
    info = start_process(cfg)
    config = OmegaConf.to_container(cfg, resolve=True)
    run = RunDir(cfg.out_dir)
    check_run_dir(cfg, run, config)
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank

    demos = load_demos(cfg)  # tasks, train/val split
    check_env_observations(cfg, demos.store)  # the env configs observe what the store holds
    if cfg.resume:
        check_resumed_store(run, demos.store)
    policy, norm = make_policy(cfg, demos, info.device)  # normalisation statistics from the train split
    ema = make_ema(policy, cfg.ema.decay, warmup=cfg.ema.warmup)
    spec = RecipeSpec.from_config(cfg, chunk_size=policy.config.expert.chunk_size, store=demos.store)
    log_setup(cfg, demos, policy, spec, norm)

    generators = make_generators(cfg, info)
    window_schedule = parse_window_schedule(cfg, spec)
    # T in calls when the stride is H (the schedule's T are <= recipe.window)
    check_window_fits(demos.store, demos.train_episodes, spec.window, spec.stride, strict_length=spec.strict_length)
    inner_lr_warmup = InnerLrWarmup(cfg.memory_schedule.inner_lr_warmup_steps,
                                    cfg.memory_schedule.inner_lr_warmup_start)
    train_data = {t: spec.windows(demos.store, policy, demos.train_episodes, generators["data"], window=t,
                                  balance_by=demos.balance_by)
                  for t in window_schedule.windows}  # one window buffer per T of the curriculum
    freeze_what_the_loss_leaves(spec, demos, policy, cfg.seed, info.device)
    loss_module = spec.loss(policy, generators["noise"], training=True, compile_step=cfg.compile_step)
    optimizer, scheduler = make_optimisation(cfg, policy)
    validate = (Validator(cfg, spec, demos.store, ema.module, demos.val_episodes, info.device, demos.balance_by)
                if demos.val_episodes.numel() else None)

    # every check passed: only now config.yaml and logs/ are written (a refused config leaves out_dir as it was),
    # by the one process that holds out_dir's lock until the run ends (a second run into it is refused here)
    lock = DirectoryLock(run.root, "out_dir").acquire() if info.is_main else None
    if info.is_main:
        run.write_config(config)
    log = make_logger(cfg, run, info)
    progress = (resume_progress(run, info, policy, ema, optimizer, scheduler, generators) if cfg.resume
                else Progress())
    training = Training(cfg=cfg, config=config, info=info, run=run, demos=demos, policy=policy, ema=ema, norm=norm,
                        generators=generators, window_schedule=window_schedule, inner_lr_warmup=inner_lr_warmup,
                        train_data=train_data, train_loss=distributed_loss(cfg, info, loss_module),
                        optimizer=optimizer, scheduler=scheduler, validate=validate, log=log, progress=progress)
    try:
        train_loop(training)
        finish(training)
    finally:
        if lock is not None:
            lock.release()


def start_process(cfg: DictConfig) -> DistInfo:
    """Torch threads, the torchrun process group (if any) and logging (rank 0 at ``log_level``)."""
    set_threads(cfg.threads)
    info = init_distributed(cfg.device)
    logging.basicConfig(level=cfg.log_level if info.is_main else logging.WARNING, force=True,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return info


@dataclass(frozen=True)
class Demos:
    """The demo store and the episodes this run trains and validates on."""

    store: DemoStore
    task_map: dict[str, dict[str, Any]]  # task name -> {"task_id", "group"}
    train_episodes: torch.Tensor  # [N_train] episode ids
    val_episodes: torch.Tensor  # [N_val] episode ids (empty: no validation)
    balance_by: dict[int, str] | None  # episode id -> the group windows are balanced over (balance=none: None)


def load_demos(cfg: DictConfig) -> Demos:
    """The store, its tasks (``tasks`` or ``env``), the train/val split and the balance groups."""
    store = DemoStore.open(cfg.data)
    task_map = resolve_tasks(store, configured_tasks(cfg))
    split = store.split_episodes(cfg.val_fraction, cfg.split_seed)
    train_episodes = task_episodes(store, task_map, split.train)
    balance_by = episode_groups(store, task_map, cfg.balance)
    val_episodes = task_episodes(store, task_map, split.val)
    if cfg.val_fraction > 0 and val_episodes.numel() == 0:
        raise ValueError(f"val_fraction={cfg.val_fraction} holds out no episode (each task needs >= 2 episodes); "
                         "collect more demos or pass val_fraction=0")
    return Demos(store, task_map, train_episodes, val_episodes, balance_by)


def make_policy(cfg: DictConfig, demos: Demos, device: torch.device) -> tuple[RecastPolicy, dict[str, Any]]:
    """The policy sized from the store, its normaliser fitted on the train split, on ``device``; and the
    normaliser's summary (frames per field)."""
    overrides = OmegaConf.to_container(cfg.policy_overrides, resolve=True)
    if trains_next_press(cfg):  # the loss's head, one class per button colour and "done"
        overrides.setdefault("next_press_classes", len(NEXT_PRESS_CLASSES))
    encoder = OmegaConf.to_container(cfg.encoder, resolve=True)
    if encoder.get("type") == "hf":
        check_dtype_on_device(encoder.get("dtype", "float32"), device)
    policy = policy_for_store(demos.store, cfg.policy, cfg.memory, chunk_size=cfg.chunk_size,
                              memory_flavour=cfg.memory_flavour,
                              encoder=encoder,
                              **overrides)
    norm = install_normalization(policy, demos.store, demos.train_episodes)
    policy.to(device)
    return policy, norm


def log_setup(cfg: DictConfig, demos: Demos, policy: RecastPolicy, spec: RecipeSpec, norm: dict[str, Any]) -> None:
    """One line: the store's tasks and split, the policy and its size, the windows, the normaliser."""
    logger.info("store %s: tasks %s, %d train / %d val episodes; policy %s/%s (%.2fM params), H=%d, "
                "windows T=%d stride %d anchor %s; normaliser from %s", demos.store.path, demos.task_map,
                demos.train_episodes.numel(), demos.val_episodes.numel(), cfg.policy, cfg.memory,
                sum(p.numel() for p in policy.parameters()) / 1e6, policy.config.expert.chunk_size,
                spec.window, spec.stride, spec.anchor, norm)


def make_logger(cfg: DictConfig, run: RunDir, info: DistInfo) -> Logger | None:
    """The TorchRL logger of ``cfg.logger`` (:func:`run_training` has run
    :func:`~recast_rl.train.checks.check_logger` before anything was written)."""
    if cfg.logger in (None, "", "none"):
        return None
    if not info.is_main:
        return None
    from torchrl.record.loggers import get_logger

    kwargs: dict[str, Any] = {}
    if cfg.logger == "wandb":
        kwargs["wandb_kwargs"] = {"project": "recast-rl", "config": OmegaConf.to_container(cfg, resolve=True)}
    return get_logger(cfg.logger, logger_name=str(run.root / "logs"), experiment_name="train", **kwargs)


def make_generators(cfg: DictConfig, info: DistInfo) -> dict[str, torch.Generator]:
    """The data and noise RNGs: rank-offset seeds (each rank samples its own windows)."""
    return {"data": torch.Generator().manual_seed(info.seed(cfg.seed)),
            "noise": torch.Generator(device=info.device).manual_seed(info.seed(cfg.seed) + 1)}


def parse_window_schedule(cfg: DictConfig, spec: RecipeSpec) -> WindowSchedule:
    """``window_schedule`` parsed (null: the recipe's T throughout)."""
    return WindowSchedule.parse(OmegaConf.to_container(cfg.window_schedule, resolve=True)
                                if cfg.window_schedule is not None else None, spec.window)


def freeze_what_the_loss_leaves(spec: RecipeSpec, demos: Demos, policy: RecastPolicy, seed: int,
                                device: torch.device) -> None:
    """Freeze the parameters the loss never reaches, found by one probe batch with its own RNGs."""
    probe_data = spec.windows(demos.store, policy, demos.train_episodes, torch.Generator().manual_seed(seed))
    probe_loss = spec.loss(policy, torch.Generator(device=device).manual_seed(seed), training=False)
    frozen = freeze_unused_parameters(policy, probe_loss, probe_data.sample().to(device))
    if frozen:
        logger.info("frozen %d parameters the loss does not use: %s", len(frozen), frozen)


def make_optimisation(cfg: DictConfig, policy: RecastPolicy) -> tuple[torch.optim.Optimizer, LRScheduler]:
    """AdamW over the trainable parameters and its warmup + cosine schedule over ``steps``."""
    optimizer = make_optimizer(policy, lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay,
                               betas=tuple(cfg.optim.betas))
    scheduler = make_scheduler(optimizer, warmup_steps=cfg.schedule.warmup_steps, total_steps=cfg.steps,
                               min_lr_ratio=cfg.schedule.min_lr_ratio)
    return optimizer, scheduler


def distributed_loss(cfg: DictConfig, info: DistInfo, loss_module: torch.nn.Module) -> torch.nn.Module:
    """The loss as the loop calls it: DDP-wrapped under torchrun (after resume: DDP broadcasts rank 0's weights)."""
    if not info.enabled:
        return loss_module
    device = info.device
    return DistributedDataParallel(loss_module, device_ids=[device] if device.type == "cuda" else None,
                                   find_unused_parameters=cfg.find_unused_parameters)
