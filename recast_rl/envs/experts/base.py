"""The common expert interface: ``expert.reset(env, seed)`` then ``expert.act(env)`` every env step.

``env`` is the raw ManiSkill env (``gym.make(...)`` or its ``.unwrapped``); experts read privileged
state from its internals and return ``pd_ee_delta_pos`` actions ``[num_envs, 4]`` (xyz delta in
[-1, 1], gripper in [-1, 1]) as a float32 tensor on the env's device.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch
from mani_skill.envs.sapien_env import BaseEnv

#: ``pd_ee_delta_pos`` for the Panda: a normalised action of 1 asks for this many metres per step
EE_DELTA_LIMIT = 0.1
GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = -1.0
REQUIRED_CONTROL_MODE = "pd_ee_delta_pos"


@runtime_checkable
class Expert(Protocol):
    """A scripted expert on privileged state."""

    def reset(self, env: Any, seed: int | None = None) -> None:
        """Start a new episode (call right after ``env.reset``); ``seed`` seeds the expert's own randomness."""

    def act(self, env: Any) -> torch.Tensor:
        """The next action ``[num_envs, 4]`` for the env's current state."""


def unwrap(env: Any) -> BaseEnv:
    """The ManiSkill ``BaseEnv`` under gym wrappers; checks the control mode the experts need."""
    base = getattr(env, "unwrapped", env)
    if not isinstance(base, BaseEnv):
        raise TypeError(f"expected a ManiSkill env (BaseEnv), got {type(base).__name__}")
    if base.control_mode != REQUIRED_CONTROL_MODE:
        raise ValueError(
            f"experts emit {REQUIRED_CONTROL_MODE!r} actions, env control_mode is {base.control_mode!r}; "
            f"make the env with control_mode={REQUIRED_CONTROL_MODE!r}"
        )
    return base


def move_toward(tcp: torch.Tensor, target: torch.Tensor, gain: float, max_action: float = 1.0) -> torch.Tensor:
    """Normalised ee-delta action ``[E, 3]`` that moves the TCP ``[E, 3]`` toward ``target`` ``[E, 3]``.

    ``max_action`` < 1 caps the commanded step: near the edge of the workspace the controller's IK
    fails on a 10 cm step and the arm stops, while smaller steps still converge.
    """
    return (gain * (target - tcp) / EE_DELTA_LIMIT).clamp(-max_action, max_action)
