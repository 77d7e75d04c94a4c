"""Nothing silent on the SO-101: a serial port that does not exist is named before any calibration hint,
and ``SO101Env.reset(seed=...)`` is refused pointing to ``set_seed``."""

from __future__ import annotations

import pytest

from recast_rl import keys
from recast_rl.envs.so101.env import SO101Env
from recast_rl.envs.so101.lerobot_backend import LeRobotBackend, PortNotFoundError, port_exists

pytest.importorskip("lerobot")

MISSING = "/dev/nonexistent"


def test_a_missing_port_is_named_before_any_calibration_hint(tmp_path):
    """No fake line installed: the real check (the path does not exist); no calibration file either."""
    assert not port_exists(MISSING) and port_exists("socket://localhost:7777") and port_exists("COM3")
    for build in (lambda: LeRobotBackend(MISSING, calibration_dir=tmp_path),
                  lambda: SO101Env(backend="lerobot", port=MISSING, calibration_dir=tmp_path)):
        with pytest.raises(PortNotFoundError, match=r"port='/dev/nonexistent' does not exist: expected the serial "
                                                    r"port of a connected, powered SO-101 follower") as err:
            build()
        assert isinstance(err.value, ConnectionError)
        assert "lerobot-find-port" in str(err.value) and "lerobot-calibrate" not in str(err.value)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_missing_port_of_two_arms_names_the_arm(monkeypatch, tmp_path):
    from tests.envs.so101.conftest import calibrated_line
    from tests.envs.so101.fake_feetech import install

    line = calibrated_line()
    install(monkeypatch, {"/dev/ttyFAKE_L": line})
    with pytest.raises(PortNotFoundError, match=r"ports\['right'\]='/dev/ttyFAKE_R' does not exist"):
        LeRobotBackend(ports={"left": "/dev/ttyFAKE_L", "right": "/dev/ttyFAKE_R"}, calibration_dir=tmp_path)
    with pytest.raises(ValueError, match=r"port='' is invalid: expected the serial port of an SO-101 follower"):
        LeRobotBackend("", calibration_dir=tmp_path)
    assert line.writes == [] and not line.is_open


def test_reset_seed_is_refused_pointing_to_set_seed(one_arm):
    port, line, cal_dir = one_arm
    with SO101Env("lerobot", port=port, calibration_dir=cal_dir, control_hz=1000) as env:
        td = env.reset()
        writes = len(line.writes)
        with pytest.raises(TypeError, match=r"SO101Env: reset\(seed=1\) is not supported; expected "
                                            r"env\.set_seed\(1\) then env\.reset\(\)"):
            env.reset(seed=1)
        with pytest.raises(TypeError, match=r"reset\(\) got keyword\(s\) \['options'\] it would ignore"):
            env.reset(options={"sequence": "T1"})
        assert len(line.writes) == writes  # nothing sent to the arm
        td.set(keys.ACTION, td.get(keys.PROPRIO).clone())
        assert not env.step(td)["next", keys.DONE].item()  # still usable
