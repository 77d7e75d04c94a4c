"""The hard recall task: train a policy on synthetic cue windows and measure its last-frame loss against
the cue-blind floor (docs/objectives.md, docs/results.md).

Frame 0's task state shows a ±1 cue, later frames show 0 and the same instruction, and only the **last**
frame's chunk depends on the cue (:func:`~recast_rl.benchmarks.recall_data.cue_windows`). A policy
without memory sees the same input at every later frame, so it cannot beat the floor
(:func:`~recast_rl.benchmarks.recall_data.cue_blind_floor`). The setting: the ``tiny`` preset, the
``fast`` memory flavour, T = 4, B = 16, two replicas, Adam 1e-3 with grad-norm clip 1 and train.py's
warmup (50 steps) + cosine decay to 0.1 x lr over 1,500 steps. Retention is the same ratio with the cue
4, 8 and 16 frames before the decision frame (past the training window).

Examples:
    >>> import torch
    >>> from recast_rl.benchmarks.recall import last_frame_ratio, recall_policy, train_recall
    >>> policy = recall_policy("shared", seed=0)
    >>> _ = train_recall(policy, seed=0, steps=2)
    >>> last_frame_ratio(policy) > 0
    True
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from typing import Any

import torch
from tensordict import TensorDict

from recast_rl.benchmarks.recall_data import ACTION_DIM, TASK_STATE_DIM, cue_blind_floor, cue_windows
from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.policy import RecastPolicy
from recast_rl.train.optim import make_scheduler
from recast_rl.train.schedules import InnerLrWarmup, WindowSchedule

logger = logging.getLogger(__name__)

PRESET, FLAVOUR = "tiny", "fast"  # the widths and the memory flavour the main job uses on CPU
WINDOW, BATCH, REPLICAS, LR, GRAD_CLIP = 4, 16, 2, 1e-3, 1.0
LEARN_STEPS, STABLE_STEPS = 1_500, 3_000
WARMUP_STEPS = 50
RETENTION_GAPS = (4, 8, 16)  # frames between the cue and the decision frame; the window's last frame is 3
EVAL_WINDOWS, EVAL_REPLICAS, EVAL_DATA_SEED, EVAL_NOISE_SEED = 128, 4, 12345, 99

#: ``windows_fn(batch, window, horizon, generator) -> (windows [B, T], cue [B])``
WindowsFn = Callable[..., tuple[TensorDict, torch.Tensor]]
#: Adam and its lr schedule (None: a constant lr), carried from one :func:`train_recall` call to the next
Optimiser = tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler | None]
LR_SCHEDULES = ("cosine", "constant")


@dataclass(frozen=True)
class RecallRecipe:
    """How :func:`train_recall` trains (the defaults: the recall tests' setting)."""

    batch: int = BATCH  # B: windows per Adam step
    window: int = WINDOW  # T of the windows (the window schedule's T when it is set)
    lr: float = LR
    grad_clip: float = GRAD_CLIP  # the grad-norm clip; 0: off
    lr_schedule: str = "cosine"  # "cosine": train.py's warmup + cosine to 0.1 x lr at total_steps; "constant"
    total_steps: int = LEARN_STEPS  # the cosine schedule's length
    window_schedule: WindowSchedule | None = None  # T per step (None: ``window`` throughout)
    inner_lr_warmup: InnerLrWarmup | None = None  # the memory's step-size warmup (None: the full step)

    def __post_init__(self) -> None:
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule={self.lr_schedule!r} is invalid: expected one of {LR_SCHEDULES}")


@cache
def floor(horizon: int) -> float:
    """The cue-blind floor of a chunk of ``horizon`` actions (cached: it is a 400,000-sample estimate)."""
    return cue_blind_floor(horizon * ACTION_DIM)


def recall_policy(memory: str, seed: int, *, preset: str = PRESET, flavour: str = FLAVOUR,
                  task_state_dim: int = TASK_STATE_DIM, **overrides: Any) -> RecastPolicy:
    """A state-only policy for the task, its weights drawn from ``seed``; the guard counts trips
    (``on_divergence="reset"``) instead of raising."""
    torch.manual_seed(seed)
    return RecastPolicy.from_preset(preset, memory, action_dim=ACTION_DIM, task_state_dim=task_state_dim,
                                    memory_flavour=flavour, on_divergence="reset", **overrides)


def train_recall(policy: RecastPolicy, seed: int, steps: int, start: int = 0, optimizer: Optimiser | None = None,
                 windows_fn: WindowsFn = cue_windows, write_source: str = "noised", burn_in: int = 0,
                 write_repeats: int = 1, *, recipe: RecallRecipe = RecallRecipe(), data_seed: int | None = None,
                 noise_seed: int | None = None, after_step: Callable[[int], None] | None = None) -> Optimiser:
    """Adam steps ``start + 1 .. start + steps`` of the recipe (by default train.py's schedule: 50 warmup steps,
    cosine to 0.1 x lr at LEARN_STEPS, then 0.1 x lr; grad-norm clip 1).

    ``windows_fn`` draws each step's data (the hard recall task by default); ``write_source``, ``burn_in``
    and ``write_repeats`` are the loss's. The data and noise generators start at ``data_seed`` and
    ``noise_seed`` (default ``seed * 7919 + start`` and ``seed + start``, the recall tests' seeding).
    ``after_step(step)`` runs after each step (e.g. an evaluation). Pass the returned optimiser back to
    continue the same run."""
    horizon = policy.config.expert.chunk_size
    data = torch.Generator().manual_seed(seed * 7919 + start if data_seed is None else data_seed)
    loss = SequentialFlowMatchingLoss(policy, replicas=REPLICAS, write_source=write_source,
                                      generator=torch.Generator().manual_seed(
                                          seed + start if noise_seed is None else noise_seed),
                                      burn_in=burn_in, write_repeats=write_repeats)
    if optimizer is None:
        adam = torch.optim.Adam(policy.parameters(), lr=recipe.lr)
        optimizer = (adam, make_scheduler(adam, warmup_steps=WARMUP_STEPS, total_steps=recipe.total_steps)
                     if recipe.lr_schedule == "cosine" else None)
    adam, scheduler = optimizer
    for step in range(start + 1, start + steps + 1):
        if recipe.inner_lr_warmup is not None and policy.memory.has_state:
            policy.memory.step_scale = recipe.inner_lr_warmup.scale_at(step)
        window = recipe.window if recipe.window_schedule is None else recipe.window_schedule.window_at(step)
        windows, _ = windows_fn(recipe.batch, window, horizon, data)
        adam.zero_grad()
        loss(windows)["loss_flow"].backward()
        if recipe.grad_clip:
            torch.nn.utils.clip_grad_norm_(policy.parameters(), recipe.grad_clip)
        adam.step()
        if scheduler is not None:
            scheduler.step()
        if after_step is not None:
            after_step(step)
    return optimizer


@torch.no_grad()
def last_frame_ratio(policy: RecastPolicy, gap: int = WINDOW - 1, *, windows_fn: WindowsFn = cue_windows,
                     write_source: str = "noised", scale: float = 1.0) -> float:
    """Last-frame loss / floor on 128 held-out windows whose decision frame lies ``gap`` frames after the cue
    (``windows_fn``'s data, the decision chunk ``scale`` x the cue; fixed data and noise)."""
    horizon = policy.config.expert.chunk_size
    windows, _ = windows_fn(EVAL_WINDOWS, gap + 1, horizon, torch.Generator().manual_seed(EVAL_DATA_SEED),
                            scale=scale)
    loss = SequentialFlowMatchingLoss(policy, replicas=EVAL_REPLICAS, write_source=write_source,
                                      generator=torch.Generator().manual_seed(EVAL_NOISE_SEED))
    return float(loss(windows)["loss_last_frame"]) / floor(horizon)


def retention(policy: RecastPolicy, gaps: tuple[int, ...] = RETENTION_GAPS) -> dict[int, float]:
    """``{gap: last_frame_ratio}`` past the training window."""
    return {gap: last_frame_ratio(policy, gap) for gap in gaps}


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Torch on one thread inside (the task's ops are tiny: a second thread only adds contention)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@dataclass(frozen=True)
class RecallResult:
    """One seed after ``steps``: its last-frame ratio, its retention by gap and its guard trips."""

    seed: int
    memory: str
    steps: int
    ratio: float
    retention: dict[int, float]
    guard_trips: int


def run_recall(seeds: tuple[int, ...], *, memory: str = "shared", preset: str = PRESET, flavour: str = FLAVOUR,
               steps: int = LEARN_STEPS) -> list[RecallResult]:
    """Train one policy per seed for ``steps`` and measure it (one thread)."""
    results = []
    with one_thread():
        for seed in seeds:
            policy = recall_policy(memory, seed, preset=preset, flavour=flavour)
            train_recall(policy, seed, steps)
            result = RecallResult(seed, memory, steps, last_frame_ratio(policy), retention(policy),
                                  getattr(policy.memory, "num_guard_resets", 0))
            logger.info("seed %d (%s, %s/%s): last-frame loss / floor %.4f, retention %s, %d guard trips", seed,
                        memory, preset, flavour, result.ratio,
                        {g: round(v, 4) for g, v in result.retention.items()}, result.guard_trips)
            results.append(result)
    return results
