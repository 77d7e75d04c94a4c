"""Scripted experts on privileged state, one interface for every task.

    expert = make_expert("ButtonSequence-v1")
    obs, info = env.reset(seed=s)          # env: the raw ManiSkill env (gym.make(...) or .unwrapped)
    expert.reset(env, seed=s)
    while not done:
        action = expert.act(env)           # float32 [num_envs, 4], pd_ee_delta_pos (xyz in [-1, 1], gripper)
        obs, reward, terminated, truncated, info = env.step(action)

SO-101 tasks (:data:`SO101_EXPERTS`) take ``pd_joint_pos`` actions instead: float32 ``[num_envs, 6]``
joint targets in radians.
"""

from __future__ import annotations

from recast_rl.envs.experts.base import Expert
from recast_rl.envs.experts.button_expert import ButtonExpert
from recast_rl.envs.experts.markov_experts import (
    MARKOV_EXPERTS,
    PickCubeExpert,
    PushCubeExpert,
    StackCubeExpert,
    WaypointExpert,
)
from recast_rl.envs.experts.so101_button_expert import SO101ButtonExpert

MEMORY_TASK_IDS: tuple[str, ...] = ("ButtonSequence-v1", "ButtonCount-v1", "RememberColor-v1")
#: SO-101 tasks -> their expert (``pd_joint_pos`` actions)
SO101_EXPERTS: dict[str, type[SO101ButtonExpert]] = {"SO101ButtonSequence-v1": SO101ButtonExpert}


def expert_task_ids() -> list[str]:
    """Every task id with a scripted expert."""
    return sorted([*MEMORY_TASK_IDS, *MARKOV_EXPERTS, *SO101_EXPERTS])


def make_expert(task_id: str) -> Expert:
    """A fresh expert for ``task_id``; raises ``KeyError`` listing the task ids that have one."""
    if task_id in MEMORY_TASK_IDS:
        return ButtonExpert()
    if task_id in MARKOV_EXPERTS:
        return MARKOV_EXPERTS[task_id]()
    if task_id in SO101_EXPERTS:
        return SO101_EXPERTS[task_id]()
    raise KeyError(f"no scripted expert for task {task_id!r}; experts exist for {expert_task_ids()}")


__all__ = [
    "MEMORY_TASK_IDS",
    "SO101_EXPERTS",
    "ButtonExpert",
    "Expert",
    "PickCubeExpert",
    "PushCubeExpert",
    "SO101ButtonExpert",
    "StackCubeExpert",
    "WaypointExpert",
    "expert_task_ids",
    "make_expert",
]
