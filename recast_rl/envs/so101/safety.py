"""Safety of the SO-101 adaptor, applied to every command before a backend sees it.

- :class:`SafetyFilter`: non-finite targets are refused (nothing is sent); targets are clipped
  to the joint limits (URDF limits, optionally narrowed) and to a maximum change per step
  relative to the last observed position (LeRobot's ``max_relative_target``). What was clipped is
  reported per joint.
- :class:`Watchdog`: a timer thread that calls ``on_timeout`` (the env holds the arm where it
  is) when no new command arrives within ``timeout_s``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from recast_rl.envs.so101.joints import JointTable

logger = logging.getLogger(__name__)


class UnsafeActionError(ValueError):
    """A command the adaptor refuses to send (non-finite entries, wrong shape)."""


@dataclass(frozen=True)
class SafeTarget:
    """A target after the safety filter."""

    joints: np.ndarray    # float64 [n_arms * 6], what may be sent, LeRobot units
    clipped: np.ndarray   # bool [n_arms * 6], True where the requested target was changed


class SafetyFilter:
    """Joint-limit and per-step clipping of absolute joint targets (LeRobot units).

    Args:
        table: the robot's joints and their URDF limits.
        max_relative_target: largest ``|target - present|`` per step, one scalar for every joint
            or ``{joint: value}`` (plain names apply to every arm); ``None`` disables it.
            Degrees for body joints, 0-100 units for the gripper.
        joint_limits: ``{joint: (lower, upper)}`` narrowing the URDF limits (plain or prefixed
            names); a range outside the URDF's is refused.
    """

    def __init__(
        self,
        table: JointTable,
        *,
        max_relative_target: float | Mapping[str, float] | None = None,
        joint_limits: Mapping[str, tuple[float, float]] | None = None,
    ) -> None:
        self.table = table
        self.max_relative = None
        if max_relative_target is not None:
            self.max_relative = table.per_joint(max_relative_target, "max_relative_target")  # [D]
            if not np.all(self.max_relative > 0):
                raise ValueError(
                    f"max_relative_target={max_relative_target!r}; expected positive values (LeRobot units per step)"
                )
        self.lower, self.upper = table.lower.copy(), table.upper.copy()  # [D]
        if joint_limits:
            lo = table.per_joint({k: v[0] for k, v in joint_limits.items()}, "joint_limits", default=table.lower)
            hi = table.per_joint({k: v[1] for k, v in joint_limits.items()}, "joint_limits", default=table.upper)
            bad = [name for name, a, b, lower, upper in zip(table.names, lo, hi, table.lower, table.upper, strict=True)
                   if not lower <= a < b <= upper]
            if bad:
                pairs = zip(table.names, table.lower, table.upper, strict=True)
                urdf = {n: (round(a, 2), round(b, 2)) for n, a, b in pairs}
                raise ValueError(
                    f"joint_limits={dict(joint_limits)!r}: joints {bad} get an empty range or one wider than the "
                    f"URDF limits {urdf}"
                )
            self.lower, self.upper = lo, hi

    def check(self, target: np.ndarray) -> np.ndarray:
        """The target as float64 [D]; refuses a wrong shape or non-finite entries, naming the joints."""
        target = np.asarray(target, dtype=np.float64)
        if target.shape != (self.table.dim,):
            raise UnsafeActionError(
                f"action of shape {tuple(target.shape)}; expected ({self.table.dim},) absolute joint targets "
                f"{list(self.table.names)}"
            )
        bad = ~np.isfinite(target)
        if bad.any():
            named = {n: float(v) for n, v, b in zip(self.table.names, target, bad, strict=True) if b}
            raise UnsafeActionError(f"non-finite action entries {named}; nothing was sent to the motors")
        return target

    def apply(self, target: np.ndarray, present: np.ndarray) -> SafeTarget:
        """Check, clip to the limits, then to ``present ± max_relative_target``."""
        requested = self.check(target)
        safe = np.clip(requested, self.lower, self.upper)
        if self.max_relative is not None:
            safe = np.clip(safe, present - self.max_relative, present + self.max_relative)
        return SafeTarget(joints=safe, clipped=safe != requested)

    def within_limits(self, joints: np.ndarray) -> np.ndarray:
        """``joints`` clipped to the limits only (for a hold at a measured position)."""
        return np.clip(np.asarray(joints, dtype=np.float64), self.lower, self.upper)


class Watchdog:
    """Calls ``on_timeout()`` once per silence longer than ``timeout_s`` (from a daemon thread).

    ``kick()`` marks a new command. ``on_timeout`` runs outside the watchdog's lock, so it may
    take the caller's own lock; it should re-check :meth:`overdue` under that lock, since a
    command can arrive while it waits. An exception in ``on_timeout`` is kept in ``error``.
    """

    def __init__(self, timeout_s: float, on_timeout: Callable[[], None]) -> None:
        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0):
            raise ValueError(f"watchdog timeout_s={timeout_s!r}; expected seconds > 0")
        self.timeout_s = float(timeout_s)
        self._on_timeout = on_timeout
        self._cond = threading.Condition()
        self._last_kick: float | None = None  # time.monotonic() of the last command; None: not armed
        self._kicks = 0
        self._fired = False  # on_timeout already ran for this silence
        self._stopped = False
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="so101-watchdog", daemon=True)
        self._thread.start()

    def kick(self) -> None:
        with self._cond:
            self._last_kick = time.monotonic()
            self._kicks += 1
            self._fired = False
            self._cond.notify()

    def overdue(self) -> bool:
        with self._cond:
            return self._last_kick is not None and time.monotonic() - self._last_kick >= self.timeout_s

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=max(1.0, 2 * self.timeout_s))

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stopped and (self._last_kick is None or self._fired):
                    self._cond.wait()
                if self._stopped:
                    return
                remaining = self._last_kick + self.timeout_s - time.monotonic()
                if remaining > 0:
                    self._cond.wait(remaining)
                    continue
                kicks = self._kicks
            try:
                self._on_timeout()
            except BaseException as err:  # kept for the caller's thread
                logger.exception("watchdog hold failed")
                self.error = err
            with self._cond:
                if self._kicks == kicks:  # no command came meanwhile: wait for the next one
                    self._fired = True
