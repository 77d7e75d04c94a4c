"""The training loop: optimise, log, validate and evaluate, checkpoint (every rank in step; rank 0 writes)."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import DictConfig
from tqdm import tqdm

from recast_rl.checkpoint import save_checkpoint
from recast_rl.train.checks import eval_env_configs
from recast_rl.train.curves import plot_curves
from recast_rl.train.distributed import DistInfo, close_distributed, gather_objects, mean_over_ranks, parameter_digest
from recast_rl.train.rng import capture_rng
from recast_rl.train.run_dir import RunDir
from recast_rl.train.schedules import InnerLrWarmup, WindowSchedule
from recast_rl.train.setup import store_fingerprint
from recast_rl.train.validator import Validator

if TYPE_CHECKING:
    from torch.optim.lr_scheduler import LRScheduler
    from torch.optim.swa_utils import AveragedModel
    from torchrl.data import TensorDictReplayBuffer
    from torchrl.record.loggers import Logger

    from recast_rl.policy import RecastPolicy
    from recast_rl.train.resume import Progress
    from recast_rl.train.run import Demos

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Training:
    """Everything the loop and its checkpoints use, built once by :func:`~recast_rl.train.run.run_training`."""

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
