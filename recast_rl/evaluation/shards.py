"""Evaluation spread over processes: a suite's episodes cut into shards, each run whole in one process.

A shard is one (policy, condition, task) and a contiguous range of episode seeds. Each process holds
the policies and env configs (sent once, when the pool starts) and runs its shards with
:func:`~recast_rl.evaluation.rollout.evaluate_episodes`: the policy and the simulator in the same
process, so nothing crosses a process boundary per policy call. On the 2-core dev machine this ran
2.2x the episodes per second of one evaluation over a 2-worker ``ParallelEnv``
(``benchmarks/eval_throughput.py``; docs/results.md, "Evaluation speed"), where the main process's
policy calls and the per-call transfers kept the cores waiting on each other.

An episode's record is a function of its seed alone (reset from the seed, generation noise from
``(noise_seed, episode seed, call)``, the fast state from W_0 at every reset, the policy batch [1]
in every shard), so any shard layout and process count give the same records:
``tests/evaluation/test_shards.py`` checks it.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import torch

from recast_rl.core.threads import set_threads
from recast_rl.core.validation import is_positive_int, require
from recast_rl.envs.config import EnvConfig
from recast_rl.evaluation.metrics import EpisodeRecord
from recast_rl.evaluation.rollout import CallTrace, evaluate_episodes
from recast_rl.evaluation.seeding import worker_quotas
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Shard:
    """Episodes ``first_seed .. first_seed + episodes - 1`` of one policy under one condition on one task."""

    policy: int  # index into the suite's policies
    label: str
    condition: str
    task: str
    first_seed: int
    episodes: int
    traced: bool = False  # record each call's W_t and progress (the progress probe)
    train_seed: int | None = None
    checkpoint: str | None = None
    frames: bool = False  # keep each episode's camera frames (videos)
    env: str | None = None  # the key of its env config in the suite's tasks (None: ``task``)

    @property
    def env_key(self) -> str:
        return self.task if self.env is None else self.env


@dataclass
class ShardResult:
    shard: Shard
    records: list[EpisodeRecord]
    trace: CallTrace | None
    frames: dict[int, torch.Tensor] | None  # episode seed -> uint8 [calls + 1, 3, H, W]


def seed_ranges(seed: int, episodes: int, parts: int) -> list[tuple[int, int]]:
    """``episodes`` seeds from ``seed`` cut into at most ``parts`` contiguous ``(first, count)`` ranges
    whose counts differ by at most one (no empty range)."""
    if episodes < 1 or parts < 1:
        raise ValueError(f"episodes={episodes}, parts={parts}: expected both >= 1")
    ranges, first = [], seed
    for count in worker_quotas(episodes, min(parts, episodes)):
        ranges.append((first, count))
        first += count
    return ranges


# --- the worker side: one pool process holds the suite's policies and tasks ----------------------
_policies: Sequence[RecastPolicy] = ()
_tasks: Mapping[str, EnvConfig] = {}
_options: dict = {}


def _start_worker(policies: Sequence[RecastPolicy], tasks: Mapping[str, EnvConfig], options: dict,
                  threads: int) -> None:
    global _policies, _tasks, _options
    set_threads(threads, "evaluation worker threads")
    _policies, _tasks, _options = policies, tasks, options


def _run(shard: Shard) -> ShardResult:
    return run_shard(shard, _policies[shard.policy], _tasks[shard.env_key], **_options)


def run_shard(shard: Shard, policy: RecastPolicy, cfg: EnvConfig, *, noise_seed: int, num_workers: int) -> ShardResult:
    """One shard's episodes, in this process (``num_workers`` simulator processes under it)."""
    trace = CallTrace() if shard.traced else None
    frames: dict[int, torch.Tensor] | None = {} if shard.frames else None
    records = evaluate_episodes(
        policy, cfg, task=shard.task, policy_label=shard.label, episodes=shard.episodes, seed=shard.first_seed,
        noise_seed=noise_seed, num_workers=num_workers, condition=shard.condition, train_seed=shard.train_seed,
        checkpoint=shard.checkpoint, trace=trace, frames=frames,
    )
    return ShardResult(shard, records, trace, frames)


def run_shards(
    shards: Sequence[Shard],
    policies: Sequence[RecastPolicy],
    tasks: Mapping[str, EnvConfig],
    *,
    processes: int,
    noise_seed: int = 0,
    num_workers: int = 0,
    threads: int = 1,
    on_result: Callable[[ShardResult], None] | None = None,
) -> list[ShardResult]:
    """Every shard's result, in the order of ``shards``.

    Args:
        processes: 0 runs the shards one after another in this process; ``n >= 1`` in a pool of ``n``
            spawned processes (each receives ``policies`` and ``tasks`` once).
        num_workers: simulator processes under each shard (0: the env in the shard's process).
        threads: torch threads of each pool process.
        on_result: called with each result as its shard finishes (in finishing order).
    """
    require(is_positive_int(processes) or (type(processes) is int and processes == 0), "processes", processes,
            "an int >= 0 (0: this process)")
    require(is_positive_int(threads), "threads", threads, "an int >= 1 (torch threads of each process)")
    options = {"noise_seed": noise_seed, "num_workers": num_workers}
    results: dict[int, ShardResult] = {}
    if processes == 0:
        for i, shard in enumerate(shards):
            results[i] = run_shard(shard, policies[shard.policy], tasks[shard.env_key], **options)
            if on_result is not None:
                on_result(results[i])
        return [results[i] for i in range(len(shards))]
    # spawn: the simulator and torch state of this process are not forked into the workers
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=processes, mp_context=context, initializer=_start_worker,
                             initargs=(list(policies), dict(tasks), options, threads)) as pool:
        futures = {pool.submit(_run, shard): i for i, shard in enumerate(shards)}
        for future in as_completed(futures):
            i = futures[future]
            results[i] = future.result()
            if on_result is not None:
                on_result(results[i])
    return [results[i] for i in range(len(shards))]
