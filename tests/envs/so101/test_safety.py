"""Safety filter (limits, max_relative_target, non-finite refusal) and the watchdog thread."""

from __future__ import annotations

import time

import numpy as np
import pytest

from recast_rl.envs.so101.joints import JointTable
from recast_rl.envs.so101.safety import SafetyFilter, UnsafeActionError, Watchdog


@pytest.fixture
def table():
    return JointTable.for_arms()


def test_joint_limits_clip_and_report(table):
    safe = SafetyFilter(table).apply(np.array([150.0, 0, 0, 0, 0, 120.0]), present=np.zeros(6))
    np.testing.assert_allclose(safe.joints, [table.upper[0], 0, 0, 0, 0, 100.0])
    np.testing.assert_array_equal(safe.clipped, [True, False, False, False, False, True])


def test_max_relative_target_scalar_and_per_joint(table):
    present = np.array([10.0, 0, 0, 0, 0, 50.0])
    target = np.array([40.0, -30.0, 2.0, 0, 0, 0.0])
    safe = SafetyFilter(table, max_relative_target=5.0).apply(target, present)
    np.testing.assert_allclose(safe.joints, [15.0, -5.0, 2.0, 0, 0, 45.0])
    np.testing.assert_array_equal(safe.clipped, [True, True, False, False, False, True])
    per_joint = dict.fromkeys(["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"], 5.0)
    safe = SafetyFilter(table, max_relative_target=per_joint | {"gripper": 30.0}).apply(target, present)
    assert safe.joints[5] == 20.0 and safe.joints[0] == 15.0
    with pytest.raises(ValueError, match="positive"):
        SafetyFilter(table, max_relative_target=0.0)


def test_non_finite_and_misshaped_actions_are_refused(table):
    f = SafetyFilter(table)
    with pytest.raises(UnsafeActionError, match=r"'elbow_flex': nan.*'gripper': inf.*nothing was sent"):
        f.apply(np.array([0, 0, np.nan, 0, 0, np.inf]), np.zeros(6))
    with pytest.raises(UnsafeActionError, match=r"shape \(5,\)"):
        f.apply(np.zeros(5), np.zeros(6))


def test_joint_limits_can_narrow_but_not_widen(table):
    f = SafetyFilter(table, joint_limits={"gripper": (10.0, 60.0)})
    safe = f.apply(np.array([0, 0, 0, 0, 0, 90.0]), np.zeros(6))
    assert safe.joints[5] == 60.0 and f.upper[0] == table.upper[0]
    with pytest.raises(ValueError, match=r"\['shoulder_pan'\]"):
        SafetyFilter(table, joint_limits={"shoulder_pan": (-200.0, 0.0)})


def test_watchdog_fires_once_per_silence_and_not_while_kicked():
    calls = []
    dog = Watchdog(0.05, lambda: calls.append(time.monotonic()))
    try:
        time.sleep(0.1)
        assert calls == []  # not armed before the first kick
        dog.kick()
        for _ in range(10):  # commands every 10 ms: never late
            time.sleep(0.01)
            dog.kick()
        assert calls == []
        time.sleep(0.25)
        assert len(calls) == 1 and dog.overdue()  # one hold per silence, however long
        dog.kick()
        time.sleep(0.25)
        assert len(calls) == 2
    finally:
        dog.stop()
    assert not dog._thread.is_alive()


def test_watchdog_keeps_the_callback_error():
    def fail():
        raise OSError("bus gone")

    dog = Watchdog(0.02, fail)
    dog.kick()
    time.sleep(0.15)
    dog.stop()
    assert isinstance(dog.error, OSError)
