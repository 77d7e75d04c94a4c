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
import functools
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from recast_rl.checkpoint import load_policy, read_checkpoint_metadata
from recast_rl.core.atomic import write_text_atomic
from recast_rl.core.validation import require
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.tasks.config_ceiling import memoryless_ceiling_for
from recast_rl.envs.video import write_mp4
from recast_rl.evaluation.conditions import FULL, RESET_EACH_CALL
from recast_rl.evaluation.metrics import EpisodeRecord, Summary, summarize_all, warn_clipped_actions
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
    videos: int = 0,
    frames: dict[VideoKey, torch.Tensor] | None = None,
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
        videos / frames: the first ``videos`` ``full`` episodes of each (policy, task) run in a rendered env
            (:func:`video_env`) as their own shard, and their camera frames go into
            ``frames[video_key(record)]`` (uint8 [calls + 1, 3, H, W]); they are evaluation episodes like the
            others (a policy without cameras ignores the images: the same records), so no episode is
            simulated twice for a video.
    """
    require(type(videos) is int and videos >= 0, "videos", videos, "an int >= 0 (rendered episodes per policy and "
            "task)")
    if videos and frames is None:
        raise ValueError(f"videos={videos} needs a frames dict to receive the rendered episodes' frames")
    shards, envs = [], dict(tasks)
    for index, p in enumerate(policies):
        for condition in conditions_for(p, conditions):
            for task, cfg in tasks.items():
                traced = traces is not None and condition == FULL and p.has_state and publishes_progress(cfg)
                shard = functools.partial(Shard, index, p.label, condition, task, traced=traced,
                                          train_seed=p.train_seed, checkpoint=p.checkpoint)
                rendered = min(videos, episodes) if condition == FULL else 0
                if rendered:
                    env, envs[env] = video_env(task, cfg, p.policy)
                    shards.append(shard(seed, rendered, frames=True, env=env))
                if episodes > rendered:
                    shards += [shard(first, count)
                               for first, count in seed_ranges(seed + rendered, episodes - rendered,
                                                               max(processes, 1))]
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

    results = run_shards(shards, [p.policy for p in policies], envs, processes=processes, noise_seed=noise_seed,
                         num_workers=num_workers, on_result=finished)
    records: list[EpisodeRecord] = []
    for result in results:  # shard order: policy, condition, task, seeds
        records += result.records
        if result.trace is not None:
            traces.setdefault(result.shard.checkpoint, CallTrace()).extend(result.trace)
        if result.frames is not None:
            frames.update({video_key(r): result.frames[r.episode_seed] for r in result.records})
    warn_clipped_actions(records, "evaluation")
    return records


def publishes_progress(cfg: EnvConfig) -> bool:
    """Whether ``cfg``'s task publishes ``("eval", "progress")``: the memory tasks, those with a memoryless ceiling."""
    return memoryless_ceiling_for(cfg) is not None


VideoKey = tuple[str, str | None, str, str, int]  # (policy label, checkpoint, condition, task, episode seed)


def video_key(record: EpisodeRecord) -> VideoKey:
    return record.policy, record.checkpoint, record.condition, record.task, record.episode_seed


def video_env(task: str, cfg: EnvConfig, policy: RecastPolicy) -> tuple[str, EnvConfig]:
    """The env a video episode of ``policy`` on ``task`` runs in, and its key among the suite's envs: the task's
    own for a policy with cameras; for one without, the task in ``rgb+state`` at 128x128 (the policy ignores the
    images, so the episode is the one the task's own env gives: ``tests/evaluation/test_shards.py``)."""
    if policy.encoder.cameras:
        return task, cfg
    return f"{task} (rendered)", dataclasses.replace(cfg, obs_mode="rgb+state", camera_size=(128, 128))


def write_videos(records: Sequence[EpisodeRecord], frames: Mapping[VideoKey, torch.Tensor], out_dir: Path, *,
                 fps: int = 4) -> list[Path]:
    """One mp4 per record whose frames ``run_suite`` rendered, named by policy, training seed, task, episode
    seed and outcome, one frame per policy call."""
    paths = []
    for r in records:
        if video_key(r) in frames:
            outcome = "success" if r.success else r.failure
            name = f"{r.policy}_seed{r.train_seed}_{r.task}_ep{r.episode_seed}_{outcome}.mp4"
            paths.append(write_mp4(frames[video_key(r)], out_dir / name, fps=fps))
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
