"""``pd_ee_delta_pos`` for ManiSkill's CPU simulator, with the root-frame end-effector pose computed once per step.

ManiSkill's :class:`~mani_skill.agents.controllers.pd_ee_pose.PDEEPosController` works out the end-effector pose in
the robot's root frame twice per control step (the step's start pose, and again for an IK argument that the CPU
branch of its IK does not read), each time with batched torch quaternion products on a batch of one. On this
project's CPU that is close to half of a button task's env step (benchmarks/cpu_controller.py).
:class:`CpuEEDeltaPosController` computes the start pose once with SAPIEN's own poses and hands the same target
(float32 rounding apart) to the same IK (pinocchio); the drive targets are set as ManiSkill sets them. Where
that shortcut does not hold (the GPU simulator, target-relative, absolute or interpolated control, several envs)
ManiSkill's ``set_action`` runs unchanged.

:class:`CpuPanda` is ManiSkill's Panda with this controller behind ``pd_ee_delta_pos``; the button tasks build it
for ``robot_uids="panda"`` (:meth:`recast_rl.envs.tasks.button_base.ButtonTaskEnv._load_agent`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import sapien
import torch
from mani_skill.agents.controllers.pd_ee_pose import PDEEPosController, PDEEPosControllerConfig
from mani_skill.agents.robots import Panda
from mani_skill.utils.structs import Pose

CONTROL_MODE = "pd_ee_delta_pos"


class CpuEEDeltaPosController(PDEEPosController):
    """ManiSkill's EE delta-position controller; on the CPU simulator one SAPIEN pose product per step."""

    def shortcut_applies(self) -> bool:
        """Whether :meth:`set_action` takes the CPU path (else ManiSkill's own)."""
        config = self.config
        return (not self.scene.gpu_sim_enabled and config.use_delta and not config.use_target
                and not config.interpolate and config.frame in ("root_translation", "body_translation")
                and len(self.ee_link._objs) == 1)

    def set_action(self, action: torch.Tensor) -> None:
        if not self.shortcut_applies():
            super().set_action(action)
            return
        action = self._preprocess_action(action)  # [1, 3] clipped and scaled to metres
        self._step = 0
        self._start_qpos = self.qpos
        start = self.root_link._objs[0].entity_pose.inv() * self.ee_link._objs[0].entity_pose  # EE in the root frame
        delta = action[0].detach().cpu().numpy().astype(np.float32)  # [3]
        if self.config.frame == "root_translation":  # delta * start: translate in the root frame, keep the rotation
            target = sapien.Pose(p=start.p + delta, q=start.q)
        else:  # body_translation: start * delta
            target = start * sapien.Pose(p=delta)
        self._target_pose = Pose.create(target, device=self.device)
        self._target_qpos = self.kinematics.compute_ik(pose=self._target_pose, q0=self.articulation.get_qpos(),
                                                       solver_config=self.config.delta_solver_config)
        if self._target_qpos is None:  # IK failed: hold the current joints, as ManiSkill does
            self._target_qpos = self._start_qpos
        self.set_drive_targets(self._target_qpos)


@dataclasses.dataclass
class CpuEEDeltaPosControllerConfig(PDEEPosControllerConfig):
    controller_cls = CpuEEDeltaPosController


class CpuPanda(Panda):
    """ManiSkill's Panda (same uid, URDF, gains and control modes) with :class:`CpuEEDeltaPosController` as the arm
    controller of ``pd_ee_delta_pos``. Not registered: an env passes the class itself to ManiSkill."""

    @property
    def _controller_configs(self) -> dict:
        configs = super()._controller_configs
        arm = configs[CONTROL_MODE]["arm"]
        if type(arm) is not PDEEPosControllerConfig:  # a ManiSkill release that changed Panda's controller
            raise TypeError(f"Panda's {CONTROL_MODE} arm controller is a {type(arm).__name__}: expected "
                            "PDEEPosControllerConfig (recast_rl.envs.cpu_controller follows ManiSkill 3's Panda)")
        fields = {f.name: getattr(arm, f.name) for f in dataclasses.fields(arm) if f.init}
        configs[CONTROL_MODE] = {**configs[CONTROL_MODE], "arm": CpuEEDeltaPosControllerConfig(**fields)}
        return configs
