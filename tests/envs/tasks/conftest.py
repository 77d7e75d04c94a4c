"""Helpers for the memory-task tests: make envs and drive the TCP with scripted moves."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import pytest
import torch

import recast_rl.envs.tasks  # noqa: F401  (registers the tasks)
from recast_rl.envs.experts.base import GRIPPER_CLOSED, move_toward
from recast_rl.envs.tasks.button_base import CAP_REST_TOP, PRESS_THRESHOLD, TCP_TIP_OFFSET

ABOVE_TCP_Z = CAP_REST_TOP + 0.02 + TCP_TIP_OFFSET  # fingertip 2 cm above the caps
DOWN_TCP_Z = CAP_REST_TOP - PRESS_THRESHOLD - 0.003 + TCP_TIP_OFFSET  # past the press threshold


class Driver:
    """Steps a raw ManiSkill env with a TCP position servo and records every step's outputs."""

    def __init__(self, env: gym.Env) -> None:
        self.env = env
        self.base = env.unwrapped
        self.terminated = False
        self.info: dict[str, Any] = {}
        self.press_log: list[int] = []  # button index of every registered press, in order

    def step(self, action: torch.Tensor) -> None:
        _, _, term, _, info = self.env.step(action)
        self.terminated = bool(term.any())
        self.info = info
        for b in torch.nonzero(self.base.pressed_this_step[0]).flatten().tolist():
            self.press_log.append(b)

    def goto(self, xyz: torch.Tensor, steps: int = 15) -> None:
        for _ in range(steps):
            tcp = self.base.agent.tcp.pose.p
            a = torch.cat([move_toward(tcp, xyz[None], 1.5), torch.tensor([[GRIPPER_CLOSED]])], -1)
            self.step(a)

    def button_xyz(self, button: int, z: float) -> torch.Tensor:
        p = self.base.button_positions[0, button].clone()
        p[2] = z
        return p

    def press(self, button: int) -> None:
        """Above the button, down past the threshold, back up."""
        self.goto(self.button_xyz(button, ABOVE_TCP_Z))
        self.goto(self.button_xyz(button, DOWN_TCP_Z), steps=8)
        self.goto(self.button_xyz(button, ABOVE_TCP_Z), steps=8)

    def idle(self, steps: int) -> None:
        for _ in range(steps):
            self.step(torch.tensor([[0.0, 0.0, 0.0, GRIPPER_CLOSED]]))


@pytest.fixture
def make_driver() -> Callable[..., Driver]:
    envs: list[gym.Env] = []

    def make(env_id: str, seed: int = 0, options: dict | None = None, **kwargs: Any) -> Driver:
        env = gym.make(env_id, obs_mode="state", **kwargs)
        envs.append(env)
        env.reset(seed=seed, options=options)
        return Driver(env)

    yield make
    for env in envs:
        env.close()
