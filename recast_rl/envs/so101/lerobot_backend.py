"""The real SO-101 through LeRobot's robot classes (``SOFollower``; ``BiSOFollower`` for two arms).

Units are LeRobot's (``use_degrees=True``): body joints in degrees, the gripper 0-100, exactly what
:class:`~recast_rl.envs.so101.env.SO101Env` speaks, so no conversion happens here.

Calibration never blocks: LeRobot's ``SOFollower.calibrate()`` asks ``input()`` (use the file or
recalibrate). This backend first checks that every serial port exists (:func:`port_exists`; a
missing one is a :class:`PortNotFoundError` naming it, before any calibration hint), then requires
a calibration (LeRobot's JSON file, or ``calibration=``) before it opens a port, raises an error
naming the file and the ``lerobot-calibrate`` command that writes it when there is none, and, when
the motors hold another calibration, writes the file's to them (what pressing ENTER at LeRobot's
prompt does).

Safety (limits, ``max_relative_target``, watchdog, non-finite refusal) is the env's job; LeRobot's
own ``max_relative_target`` stays off so each step costs one bus read, not two.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from recast_rl.envs.so101.backend import BackendObservation
from recast_rl.envs.so101.joints import DUAL_ARM, SINGLE_ARM, JointTable

logger = logging.getLogger(__name__)

SINGLE_ROBOT_TYPE = "so101_follower"
DUAL_ROBOT_TYPE = "bi_so_follower"


class CalibrationMissingError(FileNotFoundError):
    """No LeRobot calibration for an arm (run ``lerobot-calibrate`` once per arm)."""


class PortNotFoundError(ConnectionError):
    """An arm's serial port does not exist (the arm is unplugged, unpowered, or on another port)."""


def port_exists(port: str) -> bool:
    """Whether the serial device ``port`` is there. A path (``/dev/ttyACM0``) must exist; a pyserial
    URL (``socket://...``, ``loop://``) or a Windows name (``COM3``) is left to the connection."""
    if "://" in port or not os.path.isabs(port):
        return True
    return os.path.exists(port)


def require_ports_exist(ports: Mapping[str, str]) -> None:
    """Refuse a port that is not a non-empty str or does not exist (``{field: port}``), naming it."""
    for field, port in ports.items():
        if not isinstance(port, str) or not port:
            raise ValueError(f"{field}={port!r} is invalid: expected the serial port of an SO-101 follower (a str "
                             "such as '/dev/ttyACM0')")
        if not port_exists(port):
            raise PortNotFoundError(
                f"{field}={port!r} does not exist: expected the serial port of a connected, powered SO-101 follower "
                "(`lerobot-find-port` lists it); nothing was opened and no calibration was looked up"
            )


class LeRobotBackend:
    """One SO-101 follower (``port=``) or two (``ports={"left": ..., "right": ...}``).

    Args:
        port: serial port of the single arm (``lerobot-find-port`` prints it).
        ports: ``{"left": port, "right": port}`` for two arms (LeRobot's ``BiSOFollower``).
        robot_id: LeRobot's ``--robot.id``: names the calibration file ``<robot_id>.json``
            (two arms: ``<robot_id>_left.json`` and ``<robot_id>_right.json``).
        calibration_dir: where those files are; default LeRobot's
            ``$HF_LEROBOT_CALIBRATION/robots/so_follower``.
        calibration: explicit calibration instead of the file: ``{motor: MotorCalibration or dict}``
            (two arms: ``{"left": {...}, "right": {...}}``).
        cameras: LeRobot camera configs ``{name: CameraConfig}`` (two arms: ``{"left": {...},
            "right": {...}}``); all of one image size. Camera names in the env: LeRobot's
            observation keys (``wrist`` / ``left_wrist``).
        control_hz: commands are paced to at most this rate (LeRobot's ``--fps``).
        disable_torque_on_disconnect: release torque when disconnecting (keep True).
    """

    task_state_dim = 0

    def __init__(
        self,
        port: str | None = None,
        *,
        ports: Mapping[str, str] | None = None,
        robot_id: str = "so101",
        calibration_dir: str | Path | None = None,
        calibration: Mapping[str, Any] | None = None,
        cameras: Mapping[str, Any] | None = None,
        control_hz: float = 30.0,
        disable_torque_on_disconnect: bool = True,
    ) -> None:
        from lerobot.robots.bi_so_follower import BiSOFollower, BiSOFollowerConfig
        from lerobot.robots.so_follower import SOFollower, SOFollowerConfig, SOFollowerRobotConfig

        if (port is None) == (ports is None):
            raise ValueError(f"port={port!r}, ports={ports!r}; give port= (one arm) or ports={{'left','right'}} (two)")
        if ports is not None and set(ports) != set(DUAL_ARM):
            raise ValueError(f"ports keys {sorted(ports)}; expected exactly {list(DUAL_ARM)} (LeRobot's BiSOFollower)")
        if not (isinstance(control_hz, (int, float)) and control_hz > 0):
            raise ValueError(f"control_hz={control_hz!r}; expected a rate > 0")
        if not robot_id or not isinstance(robot_id, str):
            raise ValueError(f"robot_id={robot_id!r}; expected a non-empty str (LeRobot's --robot.id)")
        require_ports_exist({"port": port} if ports is None else {f"ports[{arm!r}]": ports[arm] for arm in DUAL_ARM})
        self.arms = SINGLE_ARM if ports is None else DUAL_ARM
        self.control_hz = float(control_hz)
        self.table = JointTable.for_arms(self.arms)
        cal_dir = Path(calibration_dir) if calibration_dir is not None else None
        arm_cameras = _per_arm(cameras, self.arms, "cameras")
        common = dict(
            use_degrees=True, max_relative_target=None, disable_torque_on_disconnect=disable_torque_on_disconnect
        )
        if ports is None:
            self.robot = SOFollower(SOFollowerRobotConfig(
                port=port, id=robot_id, calibration_dir=cal_dir, cameras=dict(arm_cameras[""]), **common))
            self._followers = {"": self.robot}
        else:
            self.robot = BiSOFollower(BiSOFollowerConfig(
                id=robot_id, calibration_dir=cal_dir,
                left_arm_config=SOFollowerConfig(port=ports["left"], cameras=dict(arm_cameras["left"]), **common),
                right_arm_config=SOFollowerConfig(port=ports["right"], cameras=dict(arm_cameras["right"]), **common)))
            self._followers = {"left": self.robot.left_arm, "right": self.robot.right_arm}
        self._use_calibration(_per_arm(calibration, self.arms, "calibration") if calibration is not None else None)
        self.cameras = self._camera_names()
        self.image_size = self._image_size()
        self._last_send = 0.0

    # --- construction helpers ----------------------------------------------------------------------
    def _use_calibration(self, given: Mapping[str, Mapping[str, Any]] | None) -> None:
        from lerobot.motors import MotorCalibration

        for arm, follower in self._followers.items():
            if given is not None:
                cal = {m: c if isinstance(c, MotorCalibration) else MotorCalibration(**c)
                       for m, c in given[arm].items()}
                follower.calibration = cal
                follower.bus.calibration = cal
            elif not follower.calibration:
                raise CalibrationMissingError(
                    f"no LeRobot calibration for arm {arm or 'so101'!r}: {follower.calibration_fpath} does not exist. "
                    f"Write it once with `{self.calibrate_command()}` (or pass calibration=...)"
                )
            missing = sorted(set(follower.bus.motors) - set(follower.calibration))
            if missing:
                raise ValueError(
                    f"calibration of arm {arm!r} lacks motors {missing}; expected {list(follower.bus.motors)}"
                )
            # SOFollower.connect() calls calibrate() when the motors hold another calibration;
            # LeRobot's asks input(). Ours writes the known one (LeRobot's "press ENTER" branch).
            follower.calibrate = _writer_of_known_calibration(follower)

    def calibrate_command(self) -> str:
        """The LeRobot command that writes this setup's calibration file(s)."""
        robot_id = self.robot.config.id
        cal_dir = self.robot.config.calibration_dir
        extra = f" --robot.calibration_dir={cal_dir}" if cal_dir is not None else ""
        if self.arms == SINGLE_ARM:
            return (f"lerobot-calibrate --robot.type={SINGLE_ROBOT_TYPE} --robot.port={self.robot.config.port} "
                    f"--robot.id={robot_id}{extra}")
        return (f"lerobot-calibrate --robot.type={DUAL_ROBOT_TYPE} "
                f"--robot.left_arm_config.port={self.robot.config.left_arm_config.port} "
                f"--robot.right_arm_config.port={self.robot.config.right_arm_config.port} --robot.id={robot_id}{extra}")

    def _camera_names(self) -> tuple[str, ...]:
        return tuple(f"{arm}_{cam}" if arm else cam for arm, f in self._followers.items() for cam in f.cameras)

    def _image_size(self) -> tuple[int, int]:
        sizes = {(c.height, c.width) for f in self._followers.values() for c in f.config.cameras.values()}
        if len(sizes) > 1:
            raise ValueError(f"cameras of sizes {sorted(sizes)}; expected one (height, width) for every camera")
        return sizes.pop() if sizes else (0, 0)

    # --- SO101Backend --------------------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self.robot.is_connected

    def connect(self) -> None:
        if not self.robot.is_connected:
            self.robot.connect(calibrate=True)  # calibrate() is ours: never input()

    def reset(self, seed: int | None = None) -> BackendObservation:
        """Hardware cannot reset its scene (the operator does): observe the arm as it is."""
        self._last_send = 0.0
        return self.observe()

    def send_action(self, joints: np.ndarray) -> np.ndarray:
        wait = self._last_send + 1.0 / self.control_hz - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        sent = self.robot.send_action(self.table.mapping(joints))
        self._last_send = time.perf_counter()
        return self.table.vector(sent)

    def observe(self) -> BackendObservation:
        obs = self.robot.get_observation()
        joints = np.array([obs[k] for k in self.table.action_keys], dtype=np.float64)
        # LeRobot cameras give uint8 [H, W, 3]; the env wants [3, H, W]
        images = {cam: np.ascontiguousarray(np.asarray(obs[cam]).transpose(2, 0, 1)) for cam in self.cameras}
        return BackendObservation(joints=joints, images=images)

    def disconnect(self) -> None:
        """Release torque and close every arm that is open, even after a partial connect."""
        errors = []
        for arm, follower in self._followers.items():
            try:
                if follower.is_connected:
                    follower.disconnect()  # bus.disconnect(disable_torque_on_disconnect): Torque_Enable=0 per motor
                    continue
                if follower.bus.is_connected:
                    follower.bus.disconnect(follower.config.disable_torque_on_disconnect)
                for cam in follower.cameras.values():
                    if cam.is_connected:
                        cam.disconnect()
            except Exception as err:  # try the other arm before raising
                logger.exception("disconnecting arm %r failed", arm)
                errors.append(err)
        if errors:
            raise errors[0]


def _per_arm(value: Mapping[str, Any] | None, arms: tuple[str, ...], field: str) -> dict[str, Mapping[str, Any]]:
    """Single arm: the mapping itself; two arms: ``{"left": ..., "right": ...}`` exactly."""
    if value is None:
        return {arm: {} for arm in arms}
    if arms == SINGLE_ARM:
        return {"": value}
    if set(value) != set(arms):
        raise ValueError(f"{field} keys {sorted(value)}; with two arms expected exactly {list(arms)}")
    return {arm: value[arm] for arm in arms}


def _writer_of_known_calibration(follower: Any):
    def write_known_calibration() -> None:
        logger.info("writing the known calibration of %s to its motors", follower)
        with follower.bus.torque_disabled():  # EPROM writes need the lock off; the arm is at rest on connect
            follower.bus.write_calibration(follower.calibration)

    return write_known_calibration
