"""Scripted experts for ManiSkill's Markov tabletop tasks (PushCube, PickCube, StackCube).

Each is a short chain of waypoints on privileged object poses, tracked by a TCP position servo in
``pd_ee_delta_pos`` (the gripper keeps ManiSkill's downward orientation; a cube's random yaw is
absorbed by the closing fingers). A waypoint is done when the TCP is within its tolerance (or
after a fixed number of steps for gripper moves); the last waypoint is held until the episode ends.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from mani_skill.envs.sapien_env import BaseEnv

from recast_rl.envs.experts.base import GRIPPER_CLOSED, GRIPPER_OPEN, move_toward, unwrap

MOVE_GAIN = 1.5
REACH_TOLERANCE = 0.01  # m
FINE_TOLERANCE = 0.005  # m, for placing and grasp heights
GRIPPER_STEPS = 5  # env steps for the fingers to close or open
CUBE_HALF_SIZE = 0.02  # all three tasks use 2 cm half-size cubes
SAFE_HEIGHT = 0.08  # approach height of the TCP above the table
CARRY_HEIGHT = 0.07  # StackCube: carry cube A this high (its bottom clears cube B's top by 1 cm); the
# far corner of the spawn region (x = 0.2, 0.8 m from the base) is out of reach at SAFE_HEIGHT
GRASP_DESCENT_STEPS = 8  # stop descending onto a cube after this many steps (a rotated cube can block a finger)
CARRY_STEPS = 15  # stop servoing above cube B after this many steps
PUSH_BACKOFF = 0.05  # start a push this far behind the cube centre
PUSH_HEIGHT = 0.015  # TCP height while pushing
PUSH_OVERSHOOT = 0.02  # push the cube centre this far past the goal centre's near edge
STUCK_MOTION = 0.001  # m: a step that moved the TCP less than this while far from the target is "stuck" ...
STUCK_SHRINK = 0.5  # ... and shrinks the action cap (the controller's IK fails on big steps near the
MIN_ACTION_CAP = 0.1  # workspace edge and the arm stops; smaller steps still converge), back to 1 per stage
PLACE_CLEARANCE = 0.006  # release the top cube this far above resting contact

# (env) -> target TCP position [E, 3]
TargetFn = Callable[[BaseEnv], torch.Tensor]


@dataclass(frozen=True)
class Waypoint:
    """One stage: move the TCP to ``target`` with the gripper at ``gripper``; done at ``tolerance``
    or after ``max_steps`` (or, if ``steps`` is set, after exactly that many env steps)."""

    name: str
    target: TargetFn
    gripper: float
    tolerance: float = REACH_TOLERANCE
    steps: int | None = None
    max_steps: int | None = None  # give up on the tolerance after this many steps (e.g. a cube in the way)


class WaypointExpert:
    """Runs a fixed chain of :class:`Waypoint` per env. Interface: :class:`~recast_rl.envs.experts.base.Expert`."""

    task_ids: tuple[str, ...] = ()

    def waypoints(self) -> list[Waypoint]:
        raise NotImplementedError

    def reset(self, env: Any, seed: int | None = None) -> None:
        base = self._check(env)
        self._chain = self.waypoints()
        self._stage = [0] * base.num_envs
        self._steps_in_stage = [0] * base.num_envs
        self._cap = [1.0] * base.num_envs
        self._last_tcp = base.agent.tcp.pose.p.clone()
        # the expert is deterministic given the state: seed is accepted for the common interface only
        self.seed = seed

    def _check(self, env: Any) -> BaseEnv:
        base = unwrap(env)
        if base.spec is not None and self.task_ids and base.spec.id not in self.task_ids:
            raise TypeError(f"{type(self).__name__} drives {self.task_ids}, got env {base.spec.id!r}")
        return base

    def act(self, env: Any) -> torch.Tensor:
        base = self._check(env)
        if len(self._stage) != base.num_envs:
            raise RuntimeError("call expert.reset(env, seed) after env.reset before act()")
        tcp = base.agent.tcp.pose.p  # [E, 3]
        targets = {wp.name: wp.target(base) for wp in self._chain}  # each [E, 3]
        actions = []
        for i in range(base.num_envs):
            wp = self._chain[self._stage[i]]
            n = self._steps_in_stage[i]
            if wp.steps is not None:
                done = n >= wp.steps
            else:
                reached = bool(torch.linalg.norm(tcp[i] - targets[wp.name][i]) < wp.tolerance)
                done = reached or (wp.max_steps is not None and n >= wp.max_steps)
            if done and self._stage[i] < len(self._chain) - 1:
                self._stage[i] += 1
                self._steps_in_stage[i] = 0
                self._cap[i] = 1.0
                wp = self._chain[self._stage[i]]
            elif n > 0 and wp.steps is None:
                moved = float(torch.linalg.norm(tcp[i] - self._last_tcp[i]))
                far = float(torch.linalg.norm(tcp[i] - targets[wp.name][i])) > REACH_TOLERANCE
                if moved < STUCK_MOTION and far:
                    self._cap[i] = max(MIN_ACTION_CAP, self._cap[i] * STUCK_SHRINK)
            self._steps_in_stage[i] += 1
            xyz = move_toward(tcp[i : i + 1], targets[wp.name][i : i + 1], MOVE_GAIN, self._cap[i])  # [1, 3]
            actions.append(torch.cat([xyz, torch.tensor([[wp.gripper]], device=xyz.device)], -1))
        self._last_tcp = tcp.clone()
        return torch.cat(actions).to(base.device)

    @property
    def stage_names(self) -> list[str]:
        """Current waypoint name per env."""
        return [self._chain[s].name for s in self._stage]


def _offset(pos: torch.Tensor, dx: float = 0.0, dy: float = 0.0, z: float | None = None) -> torch.Tensor:
    out = pos.clone()  # [E, 3]
    out[:, 0] += dx
    out[:, 1] += dy
    if z is not None:
        out[:, 2] = z
    return out


class PushCubeExpert(WaypointExpert):
    """PushCube-v1: get behind the cube, lower the closed gripper, push it along +x onto the goal."""

    task_ids = ("PushCube-v1",)

    def waypoints(self) -> list[Waypoint]:
        def behind_high(env: BaseEnv) -> torch.Tensor:
            return _offset(env.obj.pose.p, dx=-PUSH_BACKOFF, z=SAFE_HEIGHT)

        def behind_low(env: BaseEnv) -> torch.Tensor:
            return _offset(env.obj.pose.p, dx=-PUSH_BACKOFF, z=PUSH_HEIGHT)

        def push(env: BaseEnv) -> torch.Tensor:
            goal = env.goal_region.pose.p
            return _offset(goal, dx=-env.goal_radius + PUSH_OVERSHOOT - CUBE_HALF_SIZE, z=PUSH_HEIGHT)

        return [
            Waypoint("behind_high", behind_high, GRIPPER_CLOSED),
            Waypoint("behind_low", behind_low, GRIPPER_CLOSED),
            Waypoint("push", push, GRIPPER_CLOSED),
        ]


def _grasp_chain(cube: Callable[[BaseEnv], Any]) -> list[Waypoint]:
    """Above the cube, down, close, lift."""
    return [
        # aligned within FINE_TOLERANCE before descending, or a finger lands on the cube's top edge
        Waypoint("above", lambda env: _offset(cube(env).pose.p, z=SAFE_HEIGHT), GRIPPER_OPEN, tolerance=FINE_TOLERANCE),
        Waypoint(
            "down",
            lambda env: _offset(cube(env).pose.p, z=CUBE_HALF_SIZE),
            GRIPPER_OPEN,
            tolerance=FINE_TOLERANCE,
            max_steps=GRASP_DESCENT_STEPS,
        ),
        Waypoint("close", lambda env: _offset(cube(env).pose.p, z=CUBE_HALF_SIZE), GRIPPER_CLOSED, steps=GRIPPER_STEPS),
    ]


class PickCubeExpert(WaypointExpert):
    """PickCube-v1: grasp the cube from above and carry it to the goal point; hold still there."""

    task_ids = ("PickCube-v1",)

    def waypoints(self) -> list[Waypoint]:
        return [
            *_grasp_chain(lambda env: env.cube),
            Waypoint("to_goal", lambda env: env.goal_site.pose.p.clone(), GRIPPER_CLOSED, tolerance=0.0),
        ]


class StackCubeExpert(WaypointExpert):
    """StackCube-v1: grasp the red cube A, carry it above cube B, lower it onto B, release, back off."""

    task_ids = ("StackCube-v1",)

    def waypoints(self) -> list[Waypoint]:
        def above_b(env: BaseEnv) -> torch.Tensor:
            return _offset(env.cubeB.pose.p, z=CARRY_HEIGHT)

        def on_b(env: BaseEnv) -> torch.Tensor:
            p = env.cubeB.pose.p.clone()  # [E, 3]
            p[:, 2] += 2 * CUBE_HALF_SIZE + PLACE_CLEARANCE
            return p

        return [
            *_grasp_chain(lambda env: env.cubeA),
            Waypoint("lift", lambda env: _offset(env.cubeA.pose.p, z=CARRY_HEIGHT), GRIPPER_CLOSED),
            Waypoint("above_b", above_b, GRIPPER_CLOSED, max_steps=CARRY_STEPS),
            Waypoint("lower", on_b, GRIPPER_CLOSED, tolerance=FINE_TOLERANCE),
            Waypoint("release", on_b, GRIPPER_OPEN, steps=GRIPPER_STEPS),
            Waypoint("retreat", lambda env: _offset(env.cubeB.pose.p, z=SAFE_HEIGHT), GRIPPER_OPEN, tolerance=0.0),
        ]


MARKOV_EXPERTS: dict[str, type[WaypointExpert]] = {
    "PushCube-v1": PushCubeExpert,
    "PickCube-v1": PickCubeExpert,
    "StackCube-v1": StackCubeExpert,
}
