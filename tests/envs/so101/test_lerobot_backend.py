"""LeRobotBackend on LeRobot's real SOFollower / BiSOFollower; only the serial line is fake
(fake_feetech.py): what reaches the servos, in raw encoder steps, is checked."""

from __future__ import annotations

import numpy as np
import pytest

from recast_rl.envs.so101.lerobot_backend import CalibrationMissingError, LeRobotBackend
from tests.envs.so101.conftest import calibrated_line, calibration_dict
from tests.envs.so101.fake_feetech import install

STEPS_PER_DEGREE = 4095 / 360  # LeRobot's degree mode: raw = middle + degrees * 4095 / 360


def goals(line):
    """{motor id: last Goal_Position} as the servos received it."""
    return {w.motor_id: w.value for w in line.written("Goal_Position")}


def test_degrees_reach_the_bus_as_encoder_steps(one_arm):
    port, line, cal_dir = one_arm
    backend = LeRobotBackend(port, calibration_dir=cal_dir, control_hz=1000)
    backend.connect()
    np.testing.assert_allclose(backend.reset().joints[:4], 0.0)  # servos at the middle of their ranges
    sent = backend.send_action(np.array([45.0, -30.0, 0.0, 10.0, 90.0, 50.0]))
    np.testing.assert_allclose(sent, [45.0, -30.0, 0.0, 10.0, 90.0, 50.0])
    # body: middle 2000 (+ 2047.5 for wrist_roll's full turn), int() as LeRobot truncates; gripper 2000-3000
    assert goals(line) == {1: 2511, 2: 1658, 3: 2000, 4: 2113, 5: 3071, 6: 2500}
    obs = backend.observe().joints
    assert obs[0] == pytest.approx((2511 - 2000) / STEPS_PER_DEGREE) and obs[5] == pytest.approx(50.0)
    backend.disconnect()


def test_disconnect_releases_torque_on_every_motor(one_arm):
    port, line, cal_dir = one_arm
    backend = LeRobotBackend(port, calibration_dir=cal_dir, control_hz=1000)
    backend.connect()
    assert all(s.get("Torque_Enable") == 1 for s in line.servos.values())
    n_writes = len(line.writes)
    backend.disconnect()
    released = [w.motor_id for w in line.writes[n_writes:] if w.register == "Torque_Enable" and w.value == 0]
    assert sorted(released) == [1, 2, 3, 4, 5, 6]
    assert all(s.get("Torque_Enable") == 0 for s in line.servos.values()) and not line.is_open
    backend.disconnect()  # idempotent


def test_missing_calibration_names_the_file_and_the_command(monkeypatch, tmp_path):
    line = calibrated_line()
    install(monkeypatch, {"/dev/ttyFAKE0": line})
    with pytest.raises(CalibrationMissingError) as err:
        LeRobotBackend("/dev/ttyFAKE0", robot_id="arm7", calibration_dir=tmp_path)
    message = str(err.value)
    assert str(tmp_path / "arm7.json") in message
    assert "lerobot-calibrate --robot.type=so101_follower --robot.port=/dev/ttyFAKE0 --robot.id=arm7" in message
    assert line.writes == [] and not line.is_open  # refused before opening the port


def test_dual_arm_missing_calibration_gives_the_bimanual_command(monkeypatch, tmp_path):
    install(monkeypatch, {"/a": calibrated_line(), "/b": calibrated_line()})
    with pytest.raises(CalibrationMissingError, match=r"bi_so_follower --robot\.left_arm_config\.port=/a"):
        LeRobotBackend(ports={"left": "/a", "right": "/b"}, robot_id="bi", calibration_dir=tmp_path)


def test_explicit_calibration_needs_no_file(monkeypatch, tmp_path):
    line = calibrated_line()
    install(monkeypatch, {"/dev/ttyFAKE0": line})
    backend = LeRobotBackend("/dev/ttyFAKE0", calibration_dir=tmp_path, calibration=calibration_dict(), control_hz=1000)
    backend.connect()
    assert line.written("Homing_Offset") == []  # the motors already hold it: nothing rewritten
    backend.disconnect()


def test_motors_with_another_calibration_get_the_files_without_input(monkeypatch, tmp_path):
    from tests.envs.so101.conftest import write_calibration

    line = calibrated_line(offset=5)  # the servos hold other homing offsets than the file
    install(monkeypatch, {"/dev/ttyFAKE0": line})
    write_calibration(tmp_path, "so101")
    backend = LeRobotBackend("/dev/ttyFAKE0", calibration_dir=tmp_path, control_hz=1000)
    backend.connect()  # the autouse fixture fails the test if input() is called
    assert {w.motor_id: w.value for w in line.written("Homing_Offset")} == {i: 10 * i for i in range(1, 7)}
    assert backend.robot.is_calibrated
    backend.disconnect()


def test_a_port_that_vanishes_before_connect_fails_as_lerobot_does(monkeypatch, tmp_path):
    from tests.envs.so101.conftest import write_calibration

    lines = {"/dev/ttyGONE": calibrated_line()}
    install(monkeypatch, lines)
    write_calibration(tmp_path, "so101")
    backend = LeRobotBackend("/dev/ttyGONE", calibration_dir=tmp_path)
    del lines["/dev/ttyGONE"]  # unplugged between construction and connect
    with pytest.raises(ConnectionError, match="lerobot-find-port"):
        backend.connect()
    backend.disconnect()  # safe after a failed connect


def test_dual_arm_prefixes_route_each_half_to_its_arm(two_arms):
    ports, lines, cal_dir = two_arms
    backend = LeRobotBackend(ports=ports, robot_id="bimanual", calibration_dir=cal_dir, control_hz=1000)
    assert backend.arms == ("left", "right") and backend.table.action_keys[6] == "right_shoulder_pan.pos"
    backend.connect()
    target = np.zeros(12)
    target[0], target[6] = 30.0, -30.0  # left / right shoulder_pan
    backend.send_action(target)
    assert goals(lines["left"])[1] == 2341 and goals(lines["right"])[1] == 1658
    before = {arm: len(line.writes) for arm, line in lines.items()}
    backend.disconnect()
    for arm, line in lines.items():
        released = {w.motor_id for w in line.writes[before[arm]:] if w.register == "Torque_Enable" and w.value == 0}
        assert released == {1, 2, 3, 4, 5, 6} and not line.is_open
