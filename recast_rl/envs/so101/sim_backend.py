"""The simulated SO-101 behind :class:`~recast_rl.envs.so101.backend.SO101Backend` (ManiSkill, CPU sim).

    backend = SO101SimBackend(task="ButtonSequence-v1", cameras=("wrist",), image_size=(64, 64))
    backend.connect()
    obs = backend.reset(seed=0)            # joints in LeRobot units, images["wrist"] uint8 [3, 64, 64]
    backend.send_action(obs.joints)        # absolute targets, LeRobot units -> pd_joint_pos radians
    obs = backend.observe()                # after one control step
    obs = backend.observe(render=False)    # the same, without rendering: images == {}
    backend.sim                            # the raw ManiSkill env (scripted experts read it)
    backend.disconnect()

Units: the backend speaks LeRobot's (body joints in degrees, gripper 0-100) and converts with the
one joint table, :class:`~recast_rl.envs.so101.joints.JointTable`; the simulator speaks the URDF's
radians. Tasks: ``"ButtonSequence-v1"`` runs :data:`SO101_TASKS`' SO-101 variant of the task
(task state, success and instruction come from the task); ``"none"`` is the bare arm on the
floor of an empty scene (no task state, success ``None``).

Cameras: ``"wrist"`` is the agent's camera on ``gripper_link``. The ManiSkill env runs in state
mode and the backend renders only the cameras it reports, once per observation (SAPIEN's CPU
renderer costs tens of ms a frame): ``cameras=()`` never renders, and ``observe(render=False)``
skips the render of one observation (``SO101Env`` asks for that inside an action chunk, whose
intermediate frames nobody reads; resets always render).

Privileged access: :attr:`SO101SimBackend.sim` is the raw ManiSkill env (``BaseEnv``) under the
backend, the one documented way in for scripted experts (``expert.act(backend.sim)`` gives
``pd_joint_pos`` radians; ``backend.joints.from_sim`` turns them into this backend's units) and
tests. Stepping or resetting it directly bypasses the backend (its last observation goes stale).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import recast_rl.envs  # noqa: F401  (configures Vulkan before SAPIEN loads)
from recast_rl.envs.hooks import TaskHooks, task_hooks
from recast_rl.envs.so101.agent import REST_QPOS, SO101_UID, WRIST_CAMERA_UID
from recast_rl.envs.so101.backend import BackendObservation
from recast_rl.envs.so101.joints import SINGLE_ARM, JointTable, validate_arms

logger = logging.getLogger(__name__)

NO_TASK = "none"
EMPTY_SCENE = "Empty-v1"  # ManiSkill's empty scene: the arm alone
#: task name -> the ManiSkill task id of its SO-101 variant
SO101_TASKS: dict[str, str] = {"ButtonSequence-v1": "SO101ButtonSequence-v1"}
#: backend camera name -> the agent's sensor uid
CAMERAS: dict[str, str] = {"wrist": WRIST_CAMERA_UID}
CONTROL_MODE = "pd_joint_pos"
SIM_STEPS_PER_CONTROL = 5  # physics steps per control step (ManiSkill's default: 100 Hz sim, 20 Hz control)



def sim_task_for(task_id: str) -> str:
    """The backend ``task`` that builds ManiSkill env ``task_id`` (``"SO101ButtonSequence-v1"`` ->
    ``"ButtonSequence-v1"``; ``"Empty-v1"`` -> ``"none"``)."""
    tasks = {maniskill_id: name for name, maniskill_id in SO101_TASKS.items()} | {EMPTY_SCENE: NO_TASK}
    if task_id not in tasks:
        raise ValueError(f"task_id={task_id!r} has no simulated SO-101 task; expected one of {sorted(tasks)}")
    return tasks[task_id]


class SO101SimBackend:
    """One simulated SO-101 (a ManiSkill env on the CPU simulator) speaking LeRobot units.

    Args:
        task: ``"ButtonSequence-v1"`` (see :data:`SO101_TASKS`) or ``"none"`` (the bare arm).
        cameras: backend cameras to render, among :data:`CAMERAS` (``()``: state only, no rendering).
        image_size: ``(H, W)`` of every camera image.
        control_hz: control steps per second (integer; the physics runs ``SIM_STEPS_PER_CONTROL`` x faster).
        arms: ``("",)``; two arms are not simulated (raises ``NotImplementedError``).
        task_kwargs: constructor arguments of the task (e.g. ``{"sequence": "T1"}``).
        robot_init_qpos_noise: std (rad) of the rest-pose joint noise per episode (tasks only).
        task_state: report the task's privileged state (``False``: ``task_state`` is ``None`` and
            ``task_state_dim`` 0, as on hardware; success and instruction are still reported).
    """

    def __init__(
        self,
        task: str = "ButtonSequence-v1",
        cameras: Sequence[str] = ("wrist",),
        image_size: Sequence[int] = (64, 64),
        control_hz: float = 20.0,
        arms: Sequence[str] = SINGLE_ARM,
        task_kwargs: dict[str, Any] | None = None,
        robot_init_qpos_noise: float = 0.02,
        task_state: bool = True,
    ) -> None:
        self.arms = validate_arms(arms)
        if self.arms != SINGLE_ARM:
            raise NotImplementedError(
                f"arms={self.arms}: the simulated backend drives one SO-101. ManiSkill's multi-agent envs "
                "(a tuple of robot_uids) place no SO-101 pair and the button tasks read a single agent's TCP; "
                "use arms=('',) in sim (the lerobot backend drives two arms)"
            )
        if task != NO_TASK and task not in SO101_TASKS:
            raise ValueError(f"task={task!r}; expected {NO_TASK!r} or one of {sorted(SO101_TASKS)}")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"cameras={tuple(cameras)!r}: unknown {unknown}; expected names among {sorted(CAMERAS)}")
        if len(image_size) != 2 or any(int(s) != s or s < 1 for s in image_size):
            raise ValueError(f"image_size={tuple(image_size)!r}; expected (H, W), two positive ints")
        if int(control_hz) != control_hz or control_hz < 1:
            raise ValueError(f"control_hz={control_hz!r}; expected a positive integer (ManiSkill's control_freq)")
        if not isinstance(task_state, bool):
            raise TypeError(f"task_state={task_state!r}; expected a bool")
        if task == NO_TASK and task_kwargs:
            raise ValueError(f"task_kwargs={task_kwargs!r} given with task={NO_TASK!r}; the bare arm takes none")
        self.task = task
        self.cameras = tuple(cameras)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.control_hz = float(control_hz)
        self.task_kwargs = dict(task_kwargs or {})
        self.robot_init_qpos_noise = float(robot_init_qpos_noise)
        self.report_task_state = task_state
        self.joints = JointTable.for_arms(self.arms)
        self.task_state_dim = 0
        self._gym_env: gym.Env | None = None
        self._sim: Any = None  # the ManiSkill BaseEnv
        self._hooks: TaskHooks | None = None
        self._success: bool | None = None
        self._last: tuple[Any, dict] | None = None  # ManiSkill (obs, info) of the latest reset or step

    # --- lifecycle -------------------------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self._sim is not None

    @property
    def sim(self) -> Any:
        """The raw ManiSkill env (``BaseEnv``, one sub-scene) this backend drives; raises before ``connect()``."""
        return self._require_connected()

    @property
    def task_id(self) -> str:
        """The ManiSkill task id this backend builds."""
        return EMPTY_SCENE if self.task == NO_TASK else SO101_TASKS[self.task]

    def connect(self) -> None:
        if self.is_connected:
            return
        import recast_rl.envs.tasks  # noqa: F401  (registers the SO-101 tasks)

        H, W = self.image_size
        make_kwargs: dict[str, Any] = dict(
            obs_mode="state_dict",
            control_mode=CONTROL_MODE,
            robot_uids=SO101_UID,
            sim_backend="physx_cpu",
            sim_config=dict(
                control_freq=int(self.control_hz), sim_freq=int(self.control_hz) * SIM_STEPS_PER_CONTROL
            ),
            sensor_configs=dict(height=H, width=W),
            enhanced_determinism=True,
        )
        if self.task != NO_TASK:
            make_kwargs.update(robot_init_qpos_noise=self.robot_init_qpos_noise, **self.task_kwargs)
        self._gym_env = gym.make(self.task_id, **make_kwargs)
        self._sim = self._gym_env.unwrapped
        if self.task != NO_TASK:
            self._hooks = task_hooks(self.task_id)
        if self._hooks is not None and self.report_task_state:
            # ManiSkill resets once while building the env: the task state exists, its size is known now
            info = self._sim.get_info()
            self.task_state_dim = int(self._hooks.task_state(self._sim, self._sim.get_obs(info), info).shape[-1])
        logger.info("SO-101 sim connected: %s, cameras %s, %s Hz", self.task_id, self.cameras, self.control_hz)

    def disconnect(self) -> None:
        if self._gym_env is not None:
            self._gym_env.close()
        self._gym_env = None
        self._sim = None
        self._hooks = None
        self._last = None

    # --- episodes --------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> BackendObservation:
        sim = self._require_connected()
        obs, info = sim.reset(seed=seed)
        if self.task == NO_TASK:  # the empty scene leaves the arm at zero (stretched out): start at rest
            sim.agent.reset(torch.as_tensor(REST_QPOS, dtype=torch.float32)[None])
            sim.agent.controller.reset()
        self._success = self._flag(info)
        self._last = (obs, info)
        return self._observation(obs, info)

    def send_action(self, joints: np.ndarray) -> np.ndarray:
        """Command absolute targets [6] (LeRobot units) and run one control step; returns them as sent.

        The targets reach ``pd_joint_pos`` unchanged (converted to radians): the env's safety filter
        has clipped them already, and the simulator's joint limits stop the arm as the real ones do.
        """
        sim = self._require_connected()
        joints = np.asarray(joints, dtype=np.float64)
        if joints.shape != (self.joints.dim,):
            raise ValueError(f"joints of shape {joints.shape}; expected ({self.joints.dim},) for arms {self.arms}")
        if not np.isfinite(joints).all():
            raise ValueError(f"joints {joints.tolist()} contain non-finite values; nothing was sent")
        radians = torch.as_tensor(self.joints.to_sim(joints), dtype=torch.float32)[None]  # [1, 6]
        obs, _, _, _, info = sim.step(radians)
        self._last = (obs, info)
        self._success = self._flag(info)
        return joints.copy()

    def observe(self, render: bool = True) -> BackendObservation:
        """The observation after the last command; ``render=False`` leaves ``images`` empty (no render)."""
        self._require_connected()
        if self._last is None:
            raise RuntimeError("observe() before reset(); reset(seed) starts an episode")
        return self._observation(*self._last, render=render)

    # --- helpers ---------------------------------------------------------------------------------------
    def _require_connected(self) -> Any:
        if self._sim is None:
            raise RuntimeError("SO101SimBackend is not connected; call connect() first")
        return self._sim

    @staticmethod
    def _flag(info: dict) -> bool | None:
        return bool(info["success"][0]) if "success" in info else None

    def _observation(self, obs: Any, info: dict, render: bool = True) -> BackendObservation:
        sim = self._sim
        qpos = sim.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)  # [6] radians
        task_state, instruction = None, None
        if self._hooks is not None:
            if self.report_task_state:
                task_state = self._hooks.task_state(sim, obs, info)[0].cpu().numpy().astype(np.float32)  # [S]
            if self._hooks.instruction is not None:
                instruction = self._hooks.instruction(sim)[0]
        return BackendObservation(
            joints=self.joints.from_sim(qpos),
            images=self._render() if self.cameras and render else {},
            task_state=task_state,
            success=self._success,
            instruction=instruction,
        )

    def _render(self) -> dict[str, np.ndarray]:
        """Each backend camera's image, uint8 [3, H, W] (rgb only)."""
        sim = self._sim
        for obj in sim._hidden_objects:  # hidden from sensors, as ManiSkill does
            obj.hide_visual()
        sim.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        images = {}
        for cam in self.cameras:
            sensor = sim.scene.sensors[CAMERAS[cam]]
            sensor.capture()
            rgb = sensor.get_obs(rgb=True, depth=False, position=False, segmentation=False)["rgb"]  # [1, H, W, 3]
            images[cam] = rgb[0, ..., :3].permute(2, 0, 1).contiguous().cpu().numpy()  # [3, H, W]
        return images
