"""Fixtures for the LeRobot-backend tests: calibrated fake servo lines (see fake_feetech.py) and
LeRobot calibration files written in tmp."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from recast_rl.envs.so101.joints import JOINT_NAMES
from tests.envs.so101.fake_feetech import FakeFeetechLine, FakeServo, install

# A calibration as `lerobot-calibrate` writes it: body joints 1000-3000 (middle 2000), the gripper
# 2000-3000, wrist_roll the full turn (as LeRobot records it).
RANGES = {name: (1000, 3000) for name in JOINT_NAMES} | {"gripper": (2000, 3000), "wrist_roll": (0, 4095)}
MIDDLE = {name: (lo + hi) / 2 for name, (lo, hi) in RANGES.items()}


def calibration_dict(offset: int = 0) -> dict[str, dict[str, int]]:
    return {
        name: dict(id=i + 1, drive_mode=0, homing_offset=10 * (i + 1) + offset, range_min=RANGES[name][0],
                   range_max=RANGES[name][1])
        for i, name in enumerate(JOINT_NAMES)
    }


def write_calibration(directory: Path, robot_id: str, offset: int = 0) -> Path:
    """LeRobot's calibration JSON (``<calibration_dir>/<id>.json``)."""
    path = directory / f"{robot_id}.json"
    path.write_text(json.dumps(calibration_dict(offset), indent=4))
    return path


def calibrated_line(offset: int = 0) -> FakeFeetechLine:
    """Six servos holding ``calibration_dict(offset)``, each at the middle of its range."""
    cal = calibration_dict(offset)
    return FakeFeetechLine([
        FakeServo(c["id"], homing_offset=c["homing_offset"], range_min=c["range_min"], range_max=c["range_max"],
                  position=int(MIDDLE[name]))
        for name, c in cal.items()
    ])


@pytest.fixture
def one_arm(monkeypatch, tmp_path):
    """(port, line, calibration_dir) of one calibrated arm on a fake serial line."""
    line = calibrated_line()
    install(monkeypatch, {"/dev/ttyFAKE0": line})
    write_calibration(tmp_path, "so101")
    return "/dev/ttyFAKE0", line, tmp_path


@pytest.fixture
def two_arms(monkeypatch, tmp_path):
    """({"left": port, "right": port}, {"left": line, "right": line}, calibration_dir)."""
    lines = {"left": calibrated_line(), "right": calibrated_line()}
    ports = {"left": "/dev/ttyFAKE_L", "right": "/dev/ttyFAKE_R"}
    install(monkeypatch, {ports[arm]: line for arm, line in lines.items()})
    for arm in ("left", "right"):
        write_calibration(tmp_path, f"bimanual_{arm}")
    return ports, lines, tmp_path


@pytest.fixture(autouse=True)
def no_input(monkeypatch):
    """Calibration must never block on input(): any call fails the test."""
    def refuse(*args, **kwargs):
        raise AssertionError(f"input() was called: {args}")

    monkeypatch.setattr("builtins.input", refuse)
