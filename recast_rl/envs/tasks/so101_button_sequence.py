"""SO101ButtonSequence-v1: ButtonSequence-v1 (press coloured buttons in an instructed order) on the SO-101 arm.

The task is :class:`ButtonSequenceEnv` itself; only the robot changes. The buttons keep the Panda
task's layout (a 7 cm-pitch row of 5 cm buttons, 5 cm in front of the home point, +-1 cm jitter),
which already spans only 16 x 18 cm. The SO-101 is a much smaller arm than the Panda, so it stands
much closer: its base sits :data:`SO101_BASE_X` behind the home point, which puts every button
16-26 cm in front of its pan axis, inside the region the arm reaches with the jaws pointing down
(the expert's IK shows joint margins on every press; ``docs/so101.md``). The robot's controller is
``pd_joint_pos`` (absolute joint targets in radians), the only one the real arm's LeRobot driver
matches; the expert solves the IK itself (:mod:`recast_rl.envs.experts.so101_button_expert`).
"""

from __future__ import annotations

from typing import Any, ClassVar

import sapien
import torch
from mani_skill.utils.registration import register_env

from recast_rl.envs.hooks import register_task_hooks
from recast_rl.envs.so101.agent import REST_QPOS, SO101, SO101_UID
from recast_rl.envs.tasks.button_base import MEMORY_TASK_HOOKS, episode_limit_steps
from recast_rl.envs.tasks.button_sequence import ButtonSequenceEnv
from recast_rl.envs.tasks.programs import MAX_PROGRAM_LENGTH

SO101_TASK_ID = "SO101ButtonSequence-v1"
SO101_CONTROL_MODE = "pd_joint_pos"
SO101_BASE_X = -0.17  # m: world x of the SO-101's base (the home point is at x = 0)
#: fingertip (lowest jaw point) below ``gripper_frame_link`` in the expert's pressing pose (measured
#: from the jaw meshes with the jaws closed and tilted as the expert holds them)
SO101_TCP_TIP_OFFSET = 0.007
#: rest pose -> home takes the SO-101 expert this many policy calls (measured: ~20 steps)
SO101_STARTUP_CALLS = 3


@register_env(
    SO101_TASK_ID, max_episode_steps=episode_limit_steps(MAX_PROGRAM_LENGTH, startup_calls=SO101_STARTUP_CALLS)
)
class SO101ButtonSequenceEnv(ButtonSequenceEnv):
    """ButtonSequence-v1 on the SO-101 (``robot_uids="so101"``, ``control_mode="pd_joint_pos"``).

    Proprioception (:meth:`proprio_state`) is qpos [6] (5 body joints + the jaw, radians) then the
    TCP position [3]. Randomisations as ButtonSequence-v1; the rest pose gets N(0, ``robot_init_qpos_noise``)
    joint noise. All arguments as :class:`ButtonSequenceEnv`.
    """

    SUPPORTED_ROBOTS: ClassVar[list[str]] = [SO101_UID]
    agent: SO101
    ROBOT_BASE_POSE: ClassVar[tuple[float, ...]] = (SO101_BASE_X, 0.0, 0.0)
    TCP_TIP_OFFSET: ClassVar[float] = SO101_TCP_TIP_OFFSET

    def __init__(self, *args: Any, robot_uids: str = SO101_UID, **kwargs: Any) -> None:
        if robot_uids != SO101_UID:
            raise ValueError(f"{SO101_TASK_ID} runs on robot_uids={SO101_UID!r}, got {robot_uids!r}")
        kwargs.setdefault("control_mode", SO101_CONTROL_MODE)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        super()._initialize_episode(env_idx, options)
        # ManiSkill's table scene poses only the robots it knows: put the SO-101 at rest here
        with torch.device(self.device):
            rest = torch.as_tensor(REST_QPOS, dtype=torch.float32)  # [6]
            qpos = rest + torch.randn(len(env_idx), rest.numel()) * self.robot_init_qpos_noise  # [b, 6]
            self.agent.reset(qpos)
            self.agent.robot.set_pose(sapien.Pose(p=list(self.ROBOT_BASE_POSE)))


register_task_hooks(SO101_TASK_ID, MEMORY_TASK_HOOKS)
