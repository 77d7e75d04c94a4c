"""SO101Env on the LeRobot backend (real SOFollower, fake serial line): schema, safety in the
adaptor as the servos see it, watchdog hold, torque release on exit and on exceptions."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from recast_rl import keys
from recast_rl.envs.so101.env import CLIPPED_KEY, HELD_KEY, SO101Env
from recast_rl.envs.so101.safety import UnsafeActionError

STEPS_PER_DEGREE = 4095 / 360


def make_env(port, cal_dir, **kwargs) -> SO101Env:
    return SO101Env("lerobot", port=port, calibration_dir=cal_dir, control_hz=1000, **kwargs)


def goal_writes(line):
    return [(w.motor_id, w.value) for w in line.written("Goal_Position")]


def released(line, since: int) -> set[int]:
    return {w.motor_id for w in line.writes[since:] if w.register == "Torque_Enable" and w.value == 0}


def step(env, td, action):
    td.set(keys.ACTION, torch.tensor(action, dtype=torch.float32))
    out = env.step(td)
    return out, out["next"]


def test_specs_and_schema(one_arm):
    port, _line, cal_dir = one_arm
    with make_env(port, cal_dir, instruction="wave") as env:
        check_env_specs(env)
        assert env.observation_spec[keys.PROPRIO].shape == (6,)
        assert env.observation_spec[CLIPPED_KEY].shape == (6,)
        assert env.action_spec.space.high[0] == pytest.approx(110.0, abs=1e-3)  # the URDF limit, degrees
        td = env.reset()
        assert td[keys.INSTRUCTION] == "wave" and not td[keys.SUCCESS].item()
        _, nxt = step(env, td, [1.0, 0, 0, 0, 0, 50.0])
        assert nxt[keys.REWARD].item() == 0.0 and not nxt[keys.DONE].item()  # hardware: no success signal


def test_joint_limit_clipping_reaches_the_bus_and_is_reported(one_arm):
    port, line, cal_dir = one_arm
    with make_env(port, cal_dir) as env:
        td = env.reset()
        _, nxt = step(env, td, [150.0, 0, 0, 0, 0, 50.0])  # shoulder_pan past its 110 deg limit
        assert goal_writes(line)[0] == (1, int(2000 + env.safety.upper[0] * STEPS_PER_DEGREE))  # 3251
        assert nxt[CLIPPED_KEY].tolist() == [True, False, False, False, False, False]
        # the servo stops at its own position limit (calibrated range max 3000 = 87.9 deg here)
        assert nxt[keys.PROPRIO][0].item() == pytest.approx((3000 - 2000) / STEPS_PER_DEGREE)


def test_max_relative_target_limits_the_step_from_the_present_position(one_arm):
    port, line, cal_dir = one_arm
    with make_env(port, cal_dir, max_relative_target={"gripper": 10.0} | dict.fromkeys(
            ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"], 5.0)) as env:
        td = env.reset()  # servos at 0 deg, gripper at 50
        out, nxt = step(env, td, [45.0, 0, 0, 0, 0, 90.0])
        assert dict(goal_writes(line))[1] == 2056 and dict(goal_writes(line))[6] == 2600  # 5 deg, 50 -> 60
        assert nxt[CLIPPED_KEY].tolist() == [True, False, False, False, False, True]
        _, nxt = step(env, out["next"].clone(), [45.0, 0, 0, 0, 0, 90.0])  # the next step starts from 4.9 deg
        assert nxt[keys.PROPRIO][0].item() == pytest.approx(9.8, abs=0.2)


def test_non_finite_action_is_refused_and_nothing_is_sent(one_arm):
    port, line, cal_dir = one_arm
    with make_env(port, cal_dir) as env:
        td = env.reset()
        n = len(line.writes)
        with pytest.raises(UnsafeActionError, match="wrist_flex"):
            step(env, td, [0, 0, 0, float("nan"), 0, 50.0])
        with pytest.raises(UnsafeActionError, match="inf"):
            env.send_action({k: float("inf") for k in env.joints.action_keys})
        assert line.writes[n:] == []


def test_send_action_takes_lerobot_dicts_and_refuses_unknown_keys(one_arm):
    port, line, cal_dir = one_arm
    with make_env(port, cal_dir) as env:
        env.reset()
        action = {k: 0.0 for k in env.joints.action_keys} | {"elbow_flex.pos": 200.0}
        sent = env.send_action(action)
        assert sent["elbow_flex.pos"] == pytest.approx(env.safety.upper[2])  # clipped, and says so
        n = len(line.writes)
        with pytest.raises(KeyError, match=r"shoulder_pan\.vel"):
            env.send_action(action | {"shoulder_pan.vel": 1.0})
        assert line.writes[n:] == []


def test_watchdog_holds_the_present_position_when_the_policy_is_late(one_arm):
    port, line, cal_dir = one_arm
    with make_env(port, cal_dir, watchdog_s=0.05) as env:
        td = env.reset()
        out, nxt = step(env, td, [20.0, 0, 0, 0, 0, 50.0])
        assert not nxt[HELD_KEY].item()
        present = dict(goal_writes(line))
        n = len(line.writes)
        time.sleep(0.3)  # the policy is late
        hold = [(w.motor_id, w.value) for w in line.writes[n:] if w.register == "Goal_Position"]
        assert dict(hold) == present and len(hold) == 6  # one hold, at the observed position
        _, nxt = step(env, out["next"].clone(), [21.0, 0, 0, 0, 0, 50.0])
        assert nxt[HELD_KEY].item()  # reported on the step after the hold
        _, nxt = step(env, nxt.clone(), [22.0, 0, 0, 0, 0, 50.0])
        assert not nxt[HELD_KEY].item()


def test_exception_inside_the_context_releases_torque(one_arm):
    port, line, cal_dir = one_arm
    with pytest.raises(RuntimeError, match="operator abort"), make_env(port, cal_dir, watchdog_s=0.5) as env:
        env.reset()
        n = len(line.writes)
        raise RuntimeError("operator abort")
    assert released(line, n) == {1, 2, 3, 4, 5, 6} and not line.is_open and env.is_closed
    assert not env._watchdog._thread.is_alive()


def test_ctrl_c_inside_the_context_releases_torque(one_arm):
    port, line, cal_dir = one_arm
    with pytest.raises(KeyboardInterrupt), make_env(port, cal_dir) as env:
        env.reset()
        n = len(line.writes)
        raise KeyboardInterrupt
    assert released(line, n) == {1, 2, 3, 4, 5, 6} and not line.is_open


def test_dual_arm_env(two_arms):
    ports, lines, cal_dir = two_arms
    with SO101Env("lerobot", ports=ports, robot_id="bimanual", calibration_dir=cal_dir, control_hz=1000) as env:
        check_env_specs(env)
        assert env.action_spec.shape == (12,)
        sent = env.send_action({k: 0.0 for k in env.joints.action_keys} | {"right_wrist_flex.pos": 10.0})
        assert sent["right_wrist_flex.pos"] == 10.0 and sent["left_wrist_flex.pos"] == 0.0
        assert dict(goal_writes(lines["right"]))[4] == 2113 and dict(goal_writes(lines["left"]))[4] == 2000


def test_backend_options_with_an_instance_are_refused(one_arm):
    port, _line, cal_dir = one_arm
    from recast_rl.envs.so101.lerobot_backend import LeRobotBackend

    backend = LeRobotBackend(port, calibration_dir=cal_dir)
    with pytest.raises(TypeError, match=r"\['port'\]"):
        SO101Env(backend, port=port)
    with pytest.raises(ValueError, match="backend='mujoco'"):
        SO101Env("mujoco")
    assert np.isfinite(backend.table.upper).all()


def test_an_env_left_open_is_closed_by_its_exit_hook(one_arm):
    port, line, cal_dir = one_arm
    env = make_env(port, cal_dir)
    env.reset()
    n = len(line.writes)
    env._atexit()  # what the interpreter runs at exit for an env nobody closed
    assert released(line, n) == {1, 2, 3, 4, 5, 6} and env.is_closed and env._atexit is None
    env.close()  # closing again is harmless
