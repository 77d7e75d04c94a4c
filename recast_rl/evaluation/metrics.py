"""Per-episode records and the numbers reported from them: success rate with a Wilson 95% interval,
NCS (paper App. A.5), mean episode length and failure kinds.

NCS of one episode = first successful env step / env-step limit; a failure scores 1. Lower is
better; a policy that succeeds at once scores near 0.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

#: failure kinds of an episode that did not succeed (``"none"`` for a success)
FAILURE_KINDS: tuple[str, ...] = ("wrong_press", "extra_press", "fail", "timeout", "terminated")
Z_95 = 1.959963984540054

logger = logging.getLogger(__name__)


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% by default)."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"successes={successes}, n={n}: expected 0 <= successes <= n and n >= 1")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends: rounding must not exclude p
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


@dataclass
class EpisodeRecord:
    """One evaluated episode."""

    policy: str
    """Label of the evaluated policy (e.g. ``recast_paper``)."""
    condition: str
    """State condition: ``full``, ``reset_each_call``, ``similar_task``, ``other_task``."""
    task: str
    """Env config name (``envs/NAME.yaml``)."""
    episode_seed: int
    """Reset seed: the scene (and, with the noise seed, the generation noise)."""
    success: bool
    length: int
    """Env steps until the episode ended."""
    step_limit: int
    first_success_step: int | None
    failure: str
    """``"none"`` for a success, else one of :data:`FAILURE_KINDS`."""
    calls: int
    """Policy calls in the episode."""
    instruction: str
    drift: list[float] = field(default_factory=list)
    """‖W_{t+1} - W_0‖ after each call (empty for Matched Base)."""
    train_seed: int | None = None
    checkpoint: str | None = None
    clipped_actions: int = 0
    """Action entries the env clipped to its action bounds in the episode (ManiSkill envs; 0 elsewhere)."""

    @property
    def ncs(self) -> float:
        if not self.success or self.first_success_step is None:
            return 1.0
        return self.first_success_step / self.step_limit

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "ncs": self.ncs}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EpisodeRecord:
        return cls(**{k: v for k, v in data.items() if k != "ncs"})


def warn_clipped_actions(records: Sequence[EpisodeRecord], what: str) -> int:
    """One warning for an evaluation's episodes whose actions left the action bounds (the entries were
    clipped, as ManiSkill's normalised controllers would); returns the number of such episodes."""
    clipped = [r for r in records if r.clipped_actions]
    if clipped:
        logger.warning(
            "%s: %d of %d episodes had actions outside the action bounds, %d entries clipped in all "
            "(each episode's count is its record's clipped_actions)", what, len(clipped), len(records),
            sum(r.clipped_actions for r in clipped),
        )
    return len(clipped)


@dataclass
class Summary:
    """Success / NCS / length / failure kinds of one group of episodes."""

    policy: str
    condition: str
    task: str
    episodes: int
    successes: int
    ci_low: float
    ci_high: float
    ncs: float
    mean_length: float
    failures: dict[str, int]
    ceiling: float | None = None
    """The task's memoryless ceiling (None: not a memory task)."""
    train_seeds: int = 1

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "success_rate": self.success_rate}


def summarize(records: Sequence[EpisodeRecord], *, policy: str, condition: str, task: str,
              ceiling: float | None = None) -> Summary:
    """Pool ``records`` (one policy / condition / task, any number of training seeds)."""
    if not records:
        raise ValueError(f"no episodes for policy={policy!r}, condition={condition!r}, task={task!r}")
    n = len(records)
    successes = sum(r.success for r in records)
    low, high = wilson_interval(successes, n)
    failures = Counter(r.failure for r in records if not r.success)
    return Summary(
        policy=policy,
        condition=condition,
        task=task,
        episodes=n,
        successes=successes,
        ci_low=low,
        ci_high=high,
        ncs=sum(r.ncs for r in records) / n,
        mean_length=sum(r.length for r in records) / n,
        failures={kind: failures.get(kind, 0) for kind in FAILURE_KINDS if failures.get(kind, 0)},
        ceiling=ceiling,
        train_seeds=len({r.train_seed for r in records}),
    )


def summarize_all(records: Iterable[EpisodeRecord], ceilings: dict[str, float | None] | None = None) -> list[Summary]:
    """One :class:`Summary` per (policy, condition, task), plus an ``all`` task per (policy, condition)
    that pools every task's episodes. Order: first appearance."""
    ceilings = ceilings or {}
    groups: dict[tuple[str, str, str], list[EpisodeRecord]] = {}
    for r in records:
        groups.setdefault((r.policy, r.condition, r.task), []).append(r)
    out = [summarize(rs, policy=p, condition=c, task=t, ceiling=ceilings.get(t)) for (p, c, t), rs in groups.items()]
    pooled: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for (p, c, _), rs in groups.items():
        pooled.setdefault((p, c), []).extend(rs)
    tasks = {t for _, _, t in groups}
    if len(tasks) > 1:
        out += [summarize(rs, policy=p, condition=c, task="all") for (p, c), rs in pooled.items()]
    return out


def failure_kind(*, success: bool, truncated: bool, flags: dict[str, bool]) -> str:
    """Failure kind of a finished episode from its last step's eval flags."""
    if success:
        return "none"
    for kind in ("wrong_press", "extra_press", "fail"):
        if flags.get(kind, False):
            return kind
    return "timeout" if truncated else "terminated"
