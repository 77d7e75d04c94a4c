"""Scripted expert for the button tasks on the SO-101: the Panda expert's phases, the SO-101's own IK.

The phase machine (home, dwell, approach, press, rise; see :mod:`recast_rl.envs.experts.button_expert`)
is the same code; only the last step differs. The Panda expert turns each TCP target into a
``pd_ee_delta_pos`` action; ManiSkill's end-effector controllers need a 6-DoF IK, which the 5-DoF
SO-101 does not have for an arbitrary orientation. So this expert solves the IK itself on the
URDF chain (SAPIEN's Pinocchio model) and commands ``pd_joint_pos`` targets:

- orientation: the jaws point down, tilted :data:`TOOL_TILT` forward (away from the base), the arm's
  plane turned toward the target (pan = atan2 of the target around the pan axis), roll 0. Pointing
  down and turned toward the target is reachable by a 5-DoF arm at every position in its
  workspace, so the IK solves a full 6-D pose; the tilt keeps ``wrist_flex`` clear of its limit
  at the home height;
- each step moves the TCP goal toward the phase's target by the Panda expert's servo law
  (:func:`move_toward`, capped at :data:`MAX_STEP` m per step), warm-started from the current
  joint positions; the jaws stay closed.

An IK that does not converge, or a solution outside the URDF's joint limits, raises: the layout
is built to lie inside the arm's reach, so either is a bug, not a case to paper over.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from transforms3d.euler import euler2mat
from transforms3d.quaternions import mat2quat

from recast_rl.envs.experts.base import EE_DELTA_LIMIT, move_toward
from recast_rl.envs.experts.button_expert import MOVE_GAIN, ButtonExpert
from recast_rl.envs.so101.agent import JOINT_NAMES, SO101_UID, TCP_LINK
from recast_rl.envs.tasks.button_base import ButtonTaskEnv

REQUIRED_CONTROL_MODE = "pd_joint_pos"
TOOL_TILT = 0.6  # rad: the jaws point this far forward of straight down
MAX_STEP = 0.02  # m: the TCP goal moves at most this far per control step (0.4 m/s at 20 Hz)
IK_EPS = 1e-4
IK_MAX_ITERATIONS = 200
IK_POSITION_TOLERANCE = 1e-3  # m: a solution farther than this from its goal counts as failed
LIMIT_MARGIN = 1e-3  # rad


class SO101PointingIK:
    """Position IK for one SO-101 with the jaws pointing down-forward (base frame of the robot).

    Args:
        robot: the ManiSkill articulation of the arm (one sub-scene's model serves all: same URDF).
    """

    def __init__(self, robot: Any) -> None:
        articulation = robot._objs[0]
        self._model = articulation.create_pinocchio_model()
        names = [link.get_name() for link in articulation.get_links()]
        self._tcp_index = next(i for i, n in enumerate(names) if n.endswith(TCP_LINK))
        shoulder_index = next(i for i, n in enumerate(names) if n.endswith("shoulder_link"))
        limits = np.concatenate([j.get_limits() for j in articulation.get_active_joints()])  # [6, 2]
        self.lower, self.upper = limits[:, 0], limits[:, 1]
        # the tool's orientation at pan 0 with the jaws pointing TOOL_TILT forward of down
        reference = np.zeros(len(JOINT_NAMES))
        reference[JOINT_NAMES.index("wrist_flex")] = np.pi / 2 - TOOL_TILT
        self._model.compute_forward_kinematics(reference)
        self._tool_rotation = self._model.get_link_pose(self._tcp_index).to_transformation_matrix()[:3, :3]
        self._pan_axis_xy = self._model.get_link_pose(shoulder_index).p[:2].copy()
        self._mask = np.array([1, 1, 1, 1, 1, 0], dtype=np.int32)  # the jaw does not move the TCP

    def tcp_position(self, qpos: np.ndarray) -> np.ndarray:
        """TCP position [3] (base frame) at ``qpos`` [6]."""
        self._model.compute_forward_kinematics(qpos)
        return self._model.get_link_pose(self._tcp_index).p.copy()

    def solve(self, goal: np.ndarray, initial_qpos: np.ndarray) -> np.ndarray:
        """Joint positions [6] (radians) that put the TCP at ``goal`` [3] (base frame)."""
        pan = np.arctan2(goal[1] - self._pan_axis_xy[1], goal[0] - self._pan_axis_xy[0])
        rotation = euler2mat(0.0, 0.0, pan) @ self._tool_rotation
        pose = sapien.Pose(p=goal.tolist(), q=mat2quat(rotation))
        qpos, _, _ = self._model.compute_inverse_kinematics(
            self._tcp_index, pose, initial_qpos=initial_qpos, active_qmask=self._mask,
            eps=IK_EPS, max_iterations=IK_MAX_ITERATIONS,
        )
        qpos = np.asarray(qpos, dtype=np.float64)
        error = np.linalg.norm(self.tcp_position(qpos) - goal)
        if error > IK_POSITION_TOLERANCE:
            raise RuntimeError(f"SO-101 IK did not reach goal {goal.round(4).tolist()} (base frame): {error:.4f} m off")
        outside = self._mask.astype(bool) & ((qpos < self.lower - LIMIT_MARGIN) | (qpos > self.upper + LIMIT_MARGIN))
        if outside.any():
            bad = {JOINT_NAMES[j]: round(float(qpos[j]), 3) for j in np.flatnonzero(outside)}
            raise RuntimeError(f"SO-101 IK for goal {goal.round(4).tolist()} leaves the joint limits: {bad}")
        return qpos


class SO101ButtonExpert(ButtonExpert):
    """:class:`ButtonExpert` for the SO-101 button tasks; :meth:`act` returns ``pd_joint_pos`` targets ``[E, 6]``.

    Its presses keep the original shallow profile (3 mm past the threshold, no hold at the bottom): the
    Panda expert's housing-stop press has not been measured through the SO-101's IK.
    """

    press_overshoot = 0.003
    press_hold_steps = 0

    def reset(self, env: Any, seed: int | None = None) -> None:
        base = self._check(env)
        super().reset(env, seed)
        self._ik = SO101PointingIK(base.agent.robot)

    def _check(self, env: Any) -> ButtonTaskEnv:
        base = getattr(env, "unwrapped", env)
        if not isinstance(base, ButtonTaskEnv) or not isinstance(base, BaseEnv):
            raise TypeError(f"SO101ButtonExpert drives ButtonTaskEnv tasks, got {type(base).__name__}")
        if base.robot_uids != SO101_UID:
            raise ValueError(f"SO101ButtonExpert drives robot_uids={SO101_UID!r}, env has {base.robot_uids!r}")
        if base.control_mode != REQUIRED_CONTROL_MODE:
            raise ValueError(
                f"SO101ButtonExpert emits {REQUIRED_CONTROL_MODE!r} actions, env control_mode is "
                f"{base.control_mode!r}; make the env with control_mode={REQUIRED_CONTROL_MODE!r}"
            )
        return base

    def act(self, env: Any) -> torch.Tensor:
        base = self._check(env)
        targets = torch.from_numpy(self.tcp_targets(base)).float()  # [E, 3] world
        tcp = base.agent.tcp.pose.p.cpu().float()  # [E, 3]
        step = move_toward(tcp, targets, MOVE_GAIN, max_action=MAX_STEP / EE_DELTA_LIMIT) * EE_DELTA_LIMIT  # [E, 3]
        root = base.agent.robot.pose.p.cpu().float()  # [E, 3]; the base is not rotated
        goals = (tcp + step - root).numpy().astype(np.float64)  # [E, 3] base frame
        qpos = base.agent.robot.get_qpos().cpu().numpy().astype(np.float64)  # [E, 6]
        action = np.stack([self._ik.solve(goals[i], qpos[i]) for i in range(base.num_envs)])  # [E, 6]
        gripper = JOINT_NAMES.index("gripper")
        action[:, gripper] = self._ik.lower[gripper]  # jaws closed
        return torch.from_numpy(action).float().to(base.device)
