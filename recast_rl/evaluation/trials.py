"""Trials of a policy on one env, as in the paper's 20-trial protocol: one whole episode per trial
through a TorchRL ``Collector``, judged by the simulator's flag or an operator, logged row by row.

- :class:`TimedPolicy`: the policy as the collector calls it, timing every call.
- :func:`run_trial`: reset from the trial's seed, collect one episode, judge it -> :class:`TrialRecord`.
- :class:`TrialLog`: ``trials.jsonl`` + ``trials.csv``, flushed and fsync'ed per trial.

``recipes/so101_rollout.py`` runs them on the SO-101 (simulated or real); docs/so101.md ("Rollouts").
"""

from __future__ import annotations

import csv
import json
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from recast_rl import keys

#: ``success_fn(trial, rollout) -> bool``: the outcome of one trial (rollout ``[calls]``).
SuccessFn = Callable[[int, TensorDictBase], bool]
#: ``ready_fn(trial)``: returns once the scene is set up for the trial (hardware: the operator).
ReadyFn = Callable[[int], None]


@dataclass
class TrialRecord:
    """One row of the trial log."""

    trial: int
    seed: int
    instruction: str
    success: bool
    sim_success: bool | None  # the simulator's flag (None on hardware)
    env_steps: int
    policy_calls: int
    wall_s: float  # first policy call to the episode's end (the operator's time excluded)
    latency_ms_mean: float  # policy call (one chunk + the fast-state update), wall-clock
    latency_ms_p50: float
    latency_ms_max: float
    video: str | None


class TimedPolicy(TensorDictModuleBase):
    """The policy as the collector calls it, timing every call (``latencies_s``)."""

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)
        self.latencies_s: list[float] = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        started = time.perf_counter()
        out = self.policy(tensordict)
        self.latencies_s.append(time.perf_counter() - started)
        return out


def sim_success(trial: int, rollout: TensorDictBase) -> bool:
    """The simulator's verdict: the success flag at any env step of the trial."""
    return bool(rollout.get(("next", keys.SUCCESS)).any())


def run_trial(
    env: TransformedEnv,
    policy: TimedPolicy,
    trial: int,
    seed: int,
    *,
    success_fn: SuccessFn,
    ready_fn: ReadyFn | None = None,
    sim: bool = True,
) -> tuple[TrialRecord, TensorDictBase]:
    """One trial: reset (from ``seed``), collect one whole episode, judge it. Returns the record and
    the rollout ``[calls]`` (one row per policy call)."""
    if ready_fn is not None:
        ready_fn(trial)
    env.set_seed(seed)  # SO101Env: the next reset starts from this seed (sim scenes)
    collector = Collector(env, policy, frames_per_batch=1, trajs_per_batch=1, traj_format="cat", total_frames=-1)
    policy.latencies_s.clear()  # the collector may call the policy once on a fake input to learn its output keys
    started = time.perf_counter()
    try:
        rollout = next(iter(collector))  # [calls]: one complete episode, reset at its start
    finally:
        collector.shutdown(close_env=False)
    wall_s = time.perf_counter() - started
    rollout = rollout.reshape(-1)
    flags = rollout.get(("next", keys.SUCCESS))  # [calls, 1]
    if len(policy.latencies_s) != rollout.shape[0]:
        raise RuntimeError(f"timed {len(policy.latencies_s)} policy calls for a rollout of {rollout.shape[0]} calls")
    latencies_ms = [1000.0 * s for s in policy.latencies_s]
    record = TrialRecord(
        trial=trial,
        seed=seed,
        instruction=str(rollout[0].get_non_tensor(keys.INSTRUCTION)),
        success=bool(success_fn(trial, rollout)),
        sim_success=bool(flags.any()) if sim else None,
        env_steps=int(rollout.get(("next", keys.STEP_COUNT))[-1]),
        policy_calls=rollout.shape[0],
        wall_s=wall_s,
        latency_ms_mean=statistics.fmean(latencies_ms),
        latency_ms_p50=statistics.median(latencies_ms),
        latency_ms_max=max(latencies_ms),
        video=None,
    )
    return record, rollout


class TrialLog:
    """Appends trial records to ``trials.jsonl`` and ``trials.csv`` (flushed and fsync'ed per trial).

    Constructing it only checks that ``out_dir`` holds no earlier log; ``out_dir`` and the files are created
    with the first record, so a run refused before its first trial (a checkpoint that does not fit the arm)
    leaves ``out_dir`` as it was and the rerun is not refused."""

    def __init__(self, out_dir: str | os.PathLike) -> None:
        self.out = Path(out_dir)
        self.jsonl = self.out / "trials.jsonl"
        self.csv = self.out / "trials.csv"
        for file in (self.jsonl, self.csv):
            if file.exists():
                raise FileExistsError(f"{file} exists: write each rollout run to a new out_dir=")
        self._columns = [f.name for f in fields(TrialRecord)]
        self._started = False

    def append(self, record: TrialRecord) -> None:
        if not self._started:
            self.out.mkdir(parents=True, exist_ok=True)
            self._write(self.csv, ",".join(self._columns) + "\n")
            self._started = True
        row = asdict(record)
        self._write(self.jsonl, json.dumps(row) + "\n")
        with open(self.csv, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self._columns).writerow(row)
            f.flush()
            os.fsync(f.fileno())

    @staticmethod
    def _write(file: Path, text: str) -> None:
        with open(file, "a") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


