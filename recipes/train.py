"""Train a RecastVLA policy (or Matched Base) on a demo store with sequential flow matching.

    python recipes/train.py data=demos/buttons env=ButtonSequence policy=small memory=shared out_dir=outputs/runs/shared
    python recipes/train.py data=demos/buttons env=ButtonSequence memory=none recipe=memory out_dir=outputs/runs/base
    python recipes/train.py ... env=ButtonSequence env.obs_mode=state eval.every=100  # closed-loop eval, state obs
    python recipes/train.py ... out_dir=outputs/runs/shared resume=true           # continue a killed run
    torchrun --nproc_per_node=2 recipes/train.py data=... device=cuda     # DistributedDataParallel

``main`` reads top-down as a list of steps: checks, process and run dir, seed, data, policy and EMA,
the recipe's ``RecipeSpec`` (built once: every window buffer and loss is made from it), window
buffers, loss, optimiser, resume, loop (``train_loop``), final log. Validation uses the EMA
weights on held-out episodes with fixed windows and noise; ``checkpoints/last`` is written every
``checkpoint_every`` steps and at the end, ``checkpoints/best`` at each validation improvement.
See docs/training.md.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import hydra
import torch
from omegaconf import DictConfig, ListConfig, OmegaConf
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from recast_rl import recipe_help
from recast_rl.checkpoint import load_training_state, save_checkpoint
from recast_rl.data import DemoStore
from recast_rl.envs.config import EnvConfig, load_env_config
from recast_rl.envs.config_groups import deprecated, selected_env_config
from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.sweep import check_sweep_output
from recast_rl.threads import set_threads
from recast_rl.train.curves import LossHistory, plot_curves
from recast_rl.train.distributed import (
    DistInfo,
    close_distributed,
    gather_objects,
    init_distributed,
    mean_over_ranks,
    parameter_digest,
)
from recast_rl.train.optim import make_ema, make_optimizer, make_scheduler
from recast_rl.train.rng import capture_rng, restore_rng
from recast_rl.train.run_dir import RunDir
from recast_rl.train.schedules import InnerLrWarmup, WindowSchedule
from recast_rl.train.setup import (
    check_window_fits,
    episode_groups,
    freeze_unused_parameters,
    install_normalization,
    policy_for_store,
    resolve_tasks,
    store_fingerprint,
    task_episodes,
    window_data,
)
from recast_rl.validation import is_positive_int, require

if TYPE_CHECKING:
    from torch.optim.lr_scheduler import LRScheduler
    from torch.optim.swa_utils import AveragedModel
    from torchrl.data import TensorDictReplayBuffer
    from torchrl.record.loggers import Logger

    from recast_rl.policy import RecastPolicy

logger = logging.getLogger("train")
recipe_help.register()

#: config entries a resumed run may change (everything else must equal the saved config)
RESUME_MAY_CHANGE = ("resume", "progress", "log_level", "logger", "eval", "threads", "compile_step")
#: recipe fields added after runs were saved, with the value those runs trained with (a resume compares them so)
RECIPE_FIELDS_ADDED: dict[str, Any] = {"write_repeats": 1}
VAL_SEED_OFFSET = 7_777
#: config entries that must be ints >= 1, checked before anything is read or written
POSITIVE_INTS: dict[str, str] = {
    "batch_size": "an int >= 1 (windows per optimiser step)",
    "val_batches": "an int >= 1 (validation batches of batch_size windows; val_fraction=0 disables validation)",
    "steps": "an int >= 1 (optimiser steps)",
    "log_every": "an int >= 1 (steps between train-loss logs)",
    "val_every": "an int >= 1 (steps between validations)",
    "checkpoint_every": "an int >= 1 (steps between last checkpoints)",
}


# --- small factories ------------------------------------------------------------------------------
LOGGERS = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb"}  # name -> package it needs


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


def make_logger(cfg: DictConfig, run: RunDir, info: DistInfo) -> Logger | None:
    """The TorchRL logger of ``cfg.logger`` (``main`` has run :func:`check_logger` before anything was written)."""
    if cfg.logger in (None, "", "none"):
        return None
    if not info.is_main:
        return None
    from torchrl.record.loggers import get_logger

    kwargs: dict[str, Any] = {}
    if cfg.logger == "wandb":
        kwargs["wandb_kwargs"] = {"project": "recast-rl", "config": OmegaConf.to_container(cfg, resolve=True)}
    return get_logger(cfg.logger, logger_name=str(run.root / "logs"), experiment_name="train", **kwargs)


def eval_env_config(cfg: DictConfig) -> EnvConfig | None:
    """The env config ``env=NAME`` (and ``env.FIELD=VALUE``) composed, validated; None without ``env``."""
    return selected_env_config(cfg, cfg.eval.env_overrides, legacy_key="eval.env_overrides")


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
    legacy = OmegaConf.to_container(cfg.eval.env_overrides, resolve=True)
    if legacy:
        deprecated(f"eval.env_overrides={legacy}", "eval.task_fields, the same fields: +eval.task_fields.FIELD=VALUE")
    return {str(t): load_env_config(str(t), {**fields, **legacy}) for t in tasks}


def configured_tasks(cfg: DictConfig) -> dict[str, str] | None:
    if cfg.tasks is not None:
        return {str(k): str(v) for k, v in OmegaConf.to_container(cfg.tasks, resolve=True).items()}
    env_cfg = eval_env_config(cfg)  # checked here, before anything is written
    return {env_cfg.name: env_cfg.name} if env_cfg is not None else None


def check_run_dir(cfg: DictConfig, run: RunDir, config: dict) -> None:
    """A new run needs an empty run dir; a resumed one its checkpoint and the same config."""
    if not cfg.resume:
        if run.has_checkpoint():
            raise FileExistsError(f"out_dir={run.root} already holds a run (checkpoints/last); pass resume=true "
                                  "to continue it or choose another out_dir")
        return
    if not run.has_checkpoint():
        raise FileNotFoundError(f"resume=true but {run.last} does not exist: nothing to resume in out_dir={run.root}")
    saved = run.read_config()
    if isinstance(saved.get("recipe"), dict):  # a run saved before a recipe field existed trained without it
        saved["recipe"] = {**RECIPE_FIELDS_ADDED, **saved["recipe"]}
    changed = sorted(k for k in set(saved) | set(config)
                     if k not in RESUME_MAY_CHANGE and saved.get(k) != config.get(k))
    if changed:
        details = "; ".join(f"{k}: saved {saved.get(k)!r}, now {config.get(k)!r}" for k in changed)
        raise ValueError(f"resume=true with another config than the run in {run.root} ({details}); "
                         "resume with the saved config (config.yaml) or start a new out_dir")


@dataclass(frozen=True)
class RecipeSpec:
    """The recipe's window and loss settings, resolved once (``recipe.stride=null`` -> H): every window
    buffer (train, validation, the freezing probe) and every loss of the run is made from it."""

    window: int  # T: windows of T calls (a window_schedule's T are <= it)
    batch_size: int  # B: windows per optimiser step, per rank
    stride: int  # frames between a window's consecutive calls
    anchor: str  # where windows start: "random", "start" (episode starts) or "call" (decision frames)
    strict_length: bool  # True: episodes shorter than a window are skipped; False: one padded, masked window
    replicas: int  # noise draws per window in the flow-matching loss
    write_source: str  # what the memory writes: "noised" or "generated" actions
    burn_in: int  # leading calls of a window written to memory but not in the loss
    write_repeats: int  # the training loss applies each write 1 .. this many times (1: once, as deployed)

    @classmethod
    def from_config(cls, cfg: DictConfig, *, chunk_size: int) -> RecipeSpec:
        """``cfg.recipe`` and ``cfg.batch_size``; ``chunk_size`` (the policy's H) is the default stride."""
        recipe = cfg.recipe
        return cls(window=recipe.window, batch_size=cfg.batch_size,
                   stride=recipe.stride if recipe.stride is not None else chunk_size, anchor=recipe.anchor,
                   strict_length=recipe.strict_length, replicas=recipe.replicas, write_source=recipe.write_source,
                   burn_in=recipe.burn_in, write_repeats=recipe.write_repeats)

    def windows(self, store: DemoStore, policy: RecastPolicy, episodes: torch.Tensor, generator: torch.Generator,
                *, window: int | None = None, balance_by: dict[int, str] | None = None) -> TensorDictReplayBuffer:
        """The [B, T] window buffer over ``episodes`` (T = ``window``, default :attr:`window`)."""
        return window_data(store, policy, window=self.window if window is None else window,
                           batch_size=self.batch_size, stride=self.stride, anchor=self.anchor,
                           strict_length=self.strict_length, episodes=episodes, generator=generator,
                           balance_by=balance_by)

    def loss(self, policy: torch.nn.Module, generator: torch.Generator, *, training: bool,
             compile_step: bool = False) -> SequentialFlowMatchingLoss:
        """The sequential flow-matching loss of ``policy``, drawing its noise with ``generator``. ``training``:
        the optimised loss, with the recipe's ``write_repeats`` (validation measures one write per call, as
        deployed); ``compile_step``: through ``torch.compile``, for the training loss only."""
        return SequentialFlowMatchingLoss(policy, replicas=self.replicas, write_source=self.write_source,
                                          burn_in=self.burn_in, generator=generator, compile_step=compile_step,
                                          write_repeats=self.write_repeats if training else 1)


class Validator:
    """Mean ``loss_flow`` of the EMA policy on fixed held-out windows and noise (reseeded per call)."""

    def __init__(self, cfg: DictConfig, spec: RecipeSpec, store: DemoStore, ema_policy: torch.nn.Module,
                 episodes: torch.Tensor, device: torch.device, balance_by: dict[int, str] | None) -> None:
        self.seed = cfg.seed + VAL_SEED_OFFSET
        self.batches = cfg.val_batches
        self.data_gen = torch.Generator()
        self.noise_gen = torch.Generator(device=device)
        self.data = spec.windows(store, ema_policy, episodes, self.data_gen, balance_by=balance_by)
        self.loss = spec.loss(ema_policy, self.noise_gen, training=False)
        self.device = device

    @torch.no_grad()
    def __call__(self, autocast: Callable[[], torch.autocast]) -> float:
        self.data_gen.manual_seed(self.seed)
        self.noise_gen.manual_seed(self.seed + 1)
        total = 0.0
        for _ in range(self.batches):
            with autocast():
                total += float(self.loss(self.data.sample().to(self.device))["loss_flow"])
        return total / self.batches


# --- setup: checks, data, policy ---------------------------------------------------------------------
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
    check_logger(cfg)
    check_compile_step(cfg)
    if cfg.eval.every:
        eval_env_configs(cfg)  # the closed-loop eval envs, checked before anything is written
    check_sweep_output(cfg, "out_dir")  # -m: one out_dir per job


def check_compile_step(cfg: DictConfig) -> None:
    """``compile_step`` is a bool, and not combined with the inner-lr warmup (its step scale changes at
    every step, which would recompile the memory step every step)."""
    require(isinstance(cfg.compile_step, bool), "compile_step", cfg.compile_step, "true or false")
    if cfg.compile_step and cfg.memory_schedule.inner_lr_warmup_steps:
        raise ValueError(f"compile_step=true with memory_schedule.inner_lr_warmup_steps="
                         f"{cfg.memory_schedule.inner_lr_warmup_steps}: expected 0 (the warmup changes the memory's "
                         "step scale at every step, which recompiles the compiled step); turn one of them off")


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
    policy = policy_for_store(demos.store, cfg.policy, cfg.memory, chunk_size=cfg.chunk_size,
                              memory_flavour=cfg.memory_flavour,
                              encoder_overrides=OmegaConf.to_container(cfg.encoder_overrides, resolve=True),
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


# --- windows, loss, optimiser, resume --------------------------------------------------------------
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


@dataclass
class Progress:
    """Where the run stands: the step it starts after, the loss history, the best validation loss."""

    start_step: int = 0
    history: LossHistory = field(default_factory=LossHistory)
    best_val: float = math.inf


def resume_progress(run: RunDir, info: DistInfo, policy: RecastPolicy, ema: AveragedModel,
                    optimizer: torch.optim.Optimizer, scheduler: LRScheduler,
                    generators: dict[str, torch.Generator]) -> Progress:
    """Load ``checkpoints/last`` into the policy, EMA, optimiser, schedule and this rank's generators."""
    state = load_training_state(run.last, policy=policy, ema_policy=ema, optimizer=optimizer,
                                scheduler=scheduler)
    progress = Progress(start_step=state["step"], history=LossHistory.from_dict(state["extra"]["history"]),
                        best_val=state["extra"]["best_val"] if state["extra"]["best_val"] is not None else math.inf)
    rank_states = state["extra"]["rng_ranks"]
    if rank_states != info.world_size:
        raise ValueError(f"the checkpoint was written by {rank_states} ranks, this run has {info.world_size}: "
                         "resume with the same number of processes")
    prefix = f"rank{info.rank}."
    restore_rng({k[len(prefix):]: v for k, v in state["rng_state"].items() if k.startswith(prefix)}, generators)
    logger.info("resumed %s at step %d", run.last.resolve().name, progress.start_step)
    return progress


def distributed_loss(cfg: DictConfig, info: DistInfo, loss_module: torch.nn.Module) -> torch.nn.Module:
    """The loss as the loop calls it: DDP-wrapped under torchrun (after resume: DDP broadcasts rank 0's weights)."""
    if not info.enabled:
        return loss_module
    device = info.device
    return DistributedDataParallel(loss_module, device_ids=[device] if device.type == "cuda" else None,
                                   find_unused_parameters=cfg.find_unused_parameters)


# --- the run ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Training:
    """Everything the loop and its checkpoints use, built once by :func:`main`."""

    cfg: DictConfig
    config: dict[str, Any]  # cfg resolved: config.yaml and every checkpoint's train_config
    info: DistInfo
    run: RunDir
    demos: Demos
    policy: RecastPolicy
    ema: AveragedModel
    norm: dict[str, Any]  # the normaliser's summary, stored in every checkpoint
    generators: dict[str, torch.Generator]  # "data", "noise": saved and restored with each checkpoint
    window_schedule: WindowSchedule
    inner_lr_warmup: InnerLrWarmup
    train_data: dict[int, TensorDictReplayBuffer]  # T -> its [B, T] window buffer
    train_loss: torch.nn.Module  # the loss module, DDP-wrapped under torchrun
    optimizer: torch.optim.Optimizer
    scheduler: LRScheduler
    validate: Validator | None  # None without validation episodes
    log: Logger | None  # None with logger=null and on ranks > 0
    progress: Progress

    def autocast(self) -> torch.autocast:
        """bf16 autocast with ``precision=bf16``, a no-op with ``fp32``."""
        return torch.autocast(self.info.device.type, dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16")


@hydra.main(config_path="configs", config_name="train", version_base=None)
def main(cfg: DictConfig) -> None:
    """Checks, data, policy, windows and loss, optimiser, resume, loop (the module docstring)."""
    check_config(cfg)
    info = start_process(cfg)
    config = OmegaConf.to_container(cfg, resolve=True)
    run = RunDir(cfg.out_dir)
    check_run_dir(cfg, run, config)
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank

    demos = load_demos(cfg)  # tasks, train/val split
    policy, norm = make_policy(cfg, demos, info.device)  # normalisation statistics from the train split
    ema = make_ema(policy, cfg.ema.decay, warmup=cfg.ema.warmup)
    spec = RecipeSpec.from_config(cfg, chunk_size=policy.config.expert.chunk_size)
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

    # every check passed: only now config.yaml and logs/ are written (a refused config leaves out_dir as it was)
    if info.is_main:
        run.write_config(config)
    log = make_logger(cfg, run, info)
    progress = (resume_progress(run, info, policy, ema, optimizer, scheduler, generators) if cfg.resume
                else Progress())
    training = Training(cfg=cfg, config=config, info=info, run=run, demos=demos, policy=policy, ema=ema, norm=norm,
                        generators=generators, window_schedule=window_schedule, inner_lr_warmup=inner_lr_warmup,
                        train_data=train_data, train_loss=distributed_loss(cfg, info, loss_module),
                        optimizer=optimizer, scheduler=scheduler, validate=validate, log=log, progress=progress)
    train_loop(training)
    finish(training)


# --- the loop ---------------------------------------------------------------------------------------
def train_loop(t: Training) -> None:
    """Steps ``start_step + 1 .. steps``: optimise, log, validate / evaluate, checkpoint."""
    cfg = t.cfg
    bar = tqdm(total=cfg.steps, initial=t.progress.start_step, desc="train", unit="step",
               disable=not (cfg.progress and t.info.is_main))
    tick, tick_step = time.perf_counter(), t.progress.start_step
    for step in range(t.progress.start_step + 1, cfg.steps + 1):
        window, loss = optimiser_step(t, step)
        if step % cfg.log_every == 0 or step == cfg.steps:
            log_train_loss(t, step, loss, window, tick=tick, tick_step=tick_step, bar=bar)
            tick, tick_step = time.perf_counter(), step
        is_best = evaluate_at(t, step)
        # every rank enters checkpoint() at the same steps (it gathers RNG states); only rank 0 writes
        last = step % cfg.checkpoint_every == 0 or step == cfg.steps
        if last or is_best:
            checkpoint(t, step, last=last, best=is_best)
        bar.update(1)
    bar.close()


def optimiser_step(t: Training, step: int) -> tuple[int, torch.Tensor]:
    """One step on a [B, T] batch of the schedule's T at ``step``: its T and its (scalar) loss."""
    window = t.window_schedule.window_at(step)
    if t.policy.memory.has_state:
        t.policy.memory.step_scale = t.inner_lr_warmup.scale_at(step)
    windows = t.train_data[window].sample().to(t.info.device)  # [B, T]
    with t.autocast():
        loss = t.train_loss(windows)["loss_flow"]
    t.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if t.cfg.optim.grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(t.policy.parameters(), t.cfg.optim.grad_clip)
    t.optimizer.step()
    t.scheduler.step()
    t.ema.update_parameters(t.policy)
    return window, loss


def log_train_loss(t: Training, step: int, loss: torch.Tensor, window: int, *, tick: float, tick_step: int,
                   bar: tqdm) -> None:
    """The loss (mean over ranks), lr and frames/s since ``tick_step`` (at ``tick``): history, logger, bar."""
    value = float(mean_over_ranks(t.info, loss.detach()))
    if not t.info.is_main:
        return
    t.progress.history.train.append((step, value))
    frames_per_step = t.cfg.batch_size * window * t.info.world_size  # all ranks
    rate = frames_per_step * (step - tick_step) / max(time.perf_counter() - tick, 1e-9)
    if t.log is not None:
        t.log.log_scalar("train/loss", value, step=step)
        t.log.log_scalar("train/lr", t.scheduler.get_last_lr()[0], step=step)
        t.log.log_scalar("train/frames_per_s", rate, step=step)
    bar.set_postfix(loss=f"{value:.4f}", frames_s=f"{rate:.0f}")


def evaluate_at(t: Training, step: int) -> bool:
    """Validation and closed-loop eval where due at ``step`` (rank 0); whether its validation loss is
    the best so far (every rank gets rank 0's answer)."""
    cfg, info, progress = t.cfg, t.info, t.progress
    is_best = False
    val_step = t.validate is not None and (step % cfg.val_every == 0 or step == cfg.steps)
    if val_step and info.is_main:
        val = t.validate(t.autocast)
        progress.history.val.append((step, val))
        is_best = val < progress.best_val
        progress.best_val = min(progress.best_val, val)
        if t.log is not None:
            t.log.log_scalar("val/loss", val, step=step)
        logger.info("step %d: val loss %.4f (EMA)%s", step, val, " best" if is_best else "")
    if cfg.eval.every and info.is_main and step % cfg.eval.every == 0:
        for task, rate in closed_loop(cfg, t.ema.module, t.log, step).items():
            progress.history.success.setdefault(task, []).append((step, rate))
    if val_step:
        is_best = bool(gather_objects(info, is_best)[0])  # rank 0 validated
    return is_best


def checkpoint(t: Training, step: int, *, last: bool, best: bool) -> None:
    """Save step ``step`` (every rank gathers its RNG states and parameter digest; rank 0 writes), move
    the ``last`` / ``best`` pointers, prune, write the curves."""
    info, run, progress = t.info, t.run, t.progress
    gathered = gather_objects(info, (capture_rng(t.generators), parameter_digest(t.policy)))  # collective
    if not info.is_main:
        return
    rng, digests = [g[0] for g in gathered], [g[1] for g in gathered]
    if len(set(digests)) != 1:
        raise RuntimeError(f"step {step}: the ranks' parameters differ (sha256 {digests}); DDP lost sync")
    target = run.step_path(step)
    save_checkpoint(target, policy=t.policy, ema_policy=t.ema, optimizer=t.optimizer, scheduler=t.scheduler,
                    step=step, train_config=t.config,
                    extra={"tasks": t.demos.task_map, "store": store_fingerprint(t.demos.store),
                           "history": progress.history.to_dict(),
                           "best_val": None if math.isinf(progress.best_val) else progress.best_val,
                           "rng_ranks": info.world_size, "rank_param_sha256": digests, "normalization": t.norm},
                    rng_state={f"rank{r}.{k}": v for r, states in enumerate(rng) for k, v in states.items()})
    if best:
        run.point("best", target)
    if last:
        run.point("last", target)
    run.prune()
    progress.history.save(run.root)
    plot_curves([(run_label(t.cfg), progress.history)], run.root / "curves.png", title=str(run.root))


def finish(t: Training) -> None:
    """The final log line (rank 0); close the store and the process group."""
    if t.info.is_main:
        best_val = t.progress.best_val
        logger.info("done: %d steps, last %s, best val %s, curves %s", t.cfg.steps, t.run.last.resolve().name,
                    f"{best_val:.4f}" if not math.isinf(best_val) else "-", t.run.root / "curves.png")
    t.demos.store.close()
    close_distributed(t.info)


def closed_loop(cfg: DictConfig, policy, log, step: int) -> dict[str, float]:
    """The EMA policy's success rate in every closed-loop eval env (:func:`eval_env_configs`): ``{task: rate}``."""
    from recast_rl.train.closed_loop import closed_loop_success

    rates = {}
    for task, env_cfg in eval_env_configs(cfg).items():
        result = closed_loop_success(env_cfg, policy, episodes=cfg.eval.episodes, seed=cfg.eval.seed)
        rates[task] = result["success_rate"]
        logger.info("step %d: closed-loop success %.2f over %d episodes of %s", step, result["success_rate"],
                    cfg.eval.episodes, task)
        if log is not None:
            log.log_scalar(f"eval/success_rate/{task}", result["success_rate"], step=step)
    return rates


def run_label(cfg: DictConfig) -> str:
    return f"{cfg.memory} / {cfg.recipe.name}"


if __name__ == "__main__":
    main()
