"""An evaluation suite: several checkpoints (policies, each with one or more training seeds) on
several env configs under several state conditions, then the results folder.

    results/<name>/
      results.md        the tables (Markdown; also printed)
      episodes.json     every episode record
      summary.json      every (policy, condition, task) summary
      success.png       success per task per policy, Wilson 95% bars, memoryless ceilings
      full_vs_reset.png the same for full and reset_each_call side by side (when both were run)
      drift.png         mean ‖W_t - W_0‖ over policy calls
      videos/*.mp4      the first episodes of each (policy, task), one frame per policy call
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from recast_rl.atomic import write_text_atomic
from recast_rl.checkpoint import load_policy, read_checkpoint_metadata
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.tasks.config_ceiling import memoryless_ceiling_for
from recast_rl.envs.video import write_mp4
from recast_rl.evaluation.conditions import FULL, RESET_EACH_CALL
from recast_rl.evaluation.metrics import EpisodeRecord, Summary, summarize_all
from recast_rl.evaluation.probe import ProbeResult
from recast_rl.evaluation.report import (
    details_table,
    observation_leak_warnings,
    plot_drift,
    plot_success,
    results_table,
    write_json,
)
from recast_rl.evaluation.rollout import CallTrace
from recast_rl.evaluation.shards import Shard, ShardResult, run_shards, seed_ranges
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PolicySpec:
    """One compared policy: a label and its checkpoints (one per training seed)."""

    label: str
    checkpoints: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.checkpoints:
            raise ValueError(f"policy {self.label!r} has no checkpoint")


@dataclass(frozen=True)
class LoadedPolicy:
    label: str
    checkpoint: str
    policy: RecastPolicy
    train_seed: int | None
    metadata: dict[str, Any]

    @property
    def has_state(self) -> bool:
        return bool(self.policy.state_keys)


def load_policies(specs: Sequence[PolicySpec], *, use_ema: bool = True) -> list[LoadedPolicy]:
    """Every checkpoint of every spec, on the CPU."""
    loaded = []
    for spec in specs:
        for path in spec.checkpoints:
            meta = read_checkpoint_metadata(path)
            seed = (meta.get("train_config") or {}).get("seed")
            loaded.append(LoadedPolicy(spec.label, str(path), load_policy(path, use_ema=use_ema), seed, meta))
    return loaded


def conditions_for(policy: LoadedPolicy, conditions: Sequence[str]) -> list[str]:
    """The requested conditions that apply to ``policy`` (Matched Base has no state: ``full`` only)."""
    return [c for c in conditions if c == FULL or policy.has_state]


def run_suite(
    policies: Sequence[LoadedPolicy],
    tasks: Mapping[str, EnvConfig],
    *,
    episodes: int,
    seed: int,
    noise_seed: int = 0,
    processes: int = 0,
    num_workers: int = 0,
    conditions: Sequence[str] = (FULL,),
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    traces: dict[str, CallTrace] | None = None,
) -> list[EpisodeRecord]:
    """Every policy x applicable condition x task on the same seeds and noise.

    Args:
        processes: evaluation processes, each running whole episodes (policy and simulator together,
            :mod:`~recast_rl.evaluation.shards`); each (policy, condition, task) is cut into
            ``processes`` seed ranges. 0: everything in this process. The records do not depend on it.
        num_workers: simulator processes under each of them (a ParallelEnv; 0: none).
        on_episode: called with each record when its shard finishes.
        traces: when given, each memory policy's ``full`` episodes on the tasks that publish progress
            (those with a memoryless ceiling) are also traced call by call into ``traces[checkpoint]``,
            the progress probe's input, in the same simulation (none is run again for the probe).
    """
    shards = []
    for index, p in enumerate(policies):
        for condition in conditions_for(p, conditions):
            for task, cfg in tasks.items():
                traced = traces is not None and condition == FULL and p.has_state and publishes_progress(cfg)
                shards += [Shard(index, p.label, condition, task, first, count, traced, p.train_seed, p.checkpoint)
                           for first, count in seed_ranges(seed, episodes, max(processes, 1))]
    logger.info("evaluating %d policies x conditions x %d tasks, %d episodes each: %d shards on %s",
                len(policies), len(tasks), episodes, len(shards),
                f"{processes} processes" if processes else "this process")

    def finished(result: ShardResult) -> None:
        s = result.shard
        logger.info("%s under %s on %s, seeds %d-%d: %d/%d successes", s.label, s.condition, s.task, s.first_seed,
                    s.first_seed + s.episodes - 1, sum(r.success for r in result.records), s.episodes)
        if on_episode is not None:
            for record in result.records:
                on_episode(record)

    results = run_shards(shards, [p.policy for p in policies], tasks, processes=processes, noise_seed=noise_seed,
                         num_workers=num_workers, on_result=finished)
    records: list[EpisodeRecord] = []
    for result in results:  # shard order: policy, condition, task, seeds
        records += result.records
        if result.trace is not None:
            traces.setdefault(result.shard.checkpoint, CallTrace()).extend(result.trace)
    return records


def publishes_progress(cfg: EnvConfig) -> bool:
    """Whether ``cfg``'s task publishes ``("eval", "progress")``: the memory tasks, those with a memoryless ceiling."""
    return memoryless_ceiling_for(cfg) is not None


def record_videos(policies: Sequence[LoadedPolicy], tasks: Mapping[str, EnvConfig], out_dir: Path, *, count: int,
                  seed: int, noise_seed: int = 0, fps: int = 4, processes: int = 0) -> list[Path]:
    """mp4s of the first ``count`` evaluation episodes of each (policy, task), one frame per call.

    The same seeds and noise as the evaluation, so each video shows an episode of the table. A policy
    without cameras is rolled out in ``rgb+state`` at 128x128 (it ignores the images: same episode).
    ``processes``: as in :func:`run_suite` (one shard per policy and task).
    """
    shards, video_tasks = [], {}
    for index, p in enumerate(policies):
        for task, cfg in tasks.items():
            env = task if p.policy.encoder.cameras else f"{task} (rendered)"
            video_tasks[env] = cfg if env == task else dataclasses.replace(cfg, obs_mode="rgb+state",
                                                                           camera_size=(128, 128))
            shards.append(Shard(index, p.label, FULL, task, seed, count, train_seed=p.train_seed,
                                checkpoint=p.checkpoint, frames=True, env=env))
    results = run_shards(shards, [p.policy for p in policies], video_tasks, processes=processes,
                         noise_seed=noise_seed)
    paths = []
    for result in results:
        for r in result.records:
            outcome = "success" if r.success else r.failure
            name = f"{r.policy}_seed{r.train_seed}_{r.task}_ep{r.episode_seed}_{outcome}.mp4"
            paths.append(write_mp4(result.frames[r.episode_seed], out_dir / name, fps=fps))
    return paths


def write_results(
    out_dir: Path,
    records: Sequence[EpisodeRecord],
    tasks: Mapping[str, EnvConfig],
    *,
    memoryless: Sequence[str],
    title: str,
    command: str,
    probes: Mapping[str, ProbeResult] | None = None,
) -> tuple[str, list[Summary]]:
    """Write the results folder (module doc); returns the Markdown text and the summaries."""
    ceilings = {task: memoryless_ceiling_for(cfg) for task, cfg in tasks.items()}
    summaries = summarize_all(records, ceilings)
    conditions = list(dict.fromkeys(s.condition for s in summaries))
    parts = [f"# {title}", "", f"Command: `{command}`", ""]
    for condition in conditions:
        table = results_table(summaries, records, condition=condition)
        parts += [f"## Success, condition `{condition}`", "", table, ""]
    if FULL in conditions and RESET_EACH_CALL in conditions:
        parts += ["Full vs Reset each call: the same checkpoints; `reset_each_call` restores W_0 before every call.",
                  ""]
    parts += ["## Details (NCS: first successful env step / limit, failures 1)", "", details_table(summaries), ""]
    warnings = observation_leak_warnings(summaries, memoryless)
    if warnings:
        parts += ["## Warnings", ""] + [f"- {w}" for w in warnings] + [""]
    if probes:
        parts += ["## Linear probe of task progress from W_t (test accuracy)", "",
                  "| policy | calls train / test | from W_t | from the call index | majority count |",
                  "|---|---|---|---|---|"]
        for label, pr in probes.items():
            parts.append(f"| {label} | {pr.calls_train} / {pr.calls_test} | {pr.accuracy_state:.3f} | "
                         f"{pr.accuracy_call_index:.3f} | {pr.accuracy_majority:.3f} |")
        parts.append("")
    text = "\n".join(parts)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / "results.md", text + "\n")
    write_json(out_dir / "episodes.json", [r.to_dict() for r in records])
    write_json(out_dir / "summary.json", {"summaries": [s.to_dict() for s in summaries],
                                          "probes": {k: v.to_dict() for k, v in (probes or {}).items()},
                                          "warnings": warnings})
    plot_success(summaries, out_dir / "success.png")
    if FULL in conditions and RESET_EACH_CALL in conditions:
        plot_success(summaries, out_dir / "full_vs_reset.png", conditions=[FULL, RESET_EACH_CALL])
    plot_drift(records, out_dir / "drift.png")
    return text, summaries
