"""Scripted expert for the button tasks (ButtonSequence, ButtonCount, RememberColor).

Every press starts from the home region: the expert moves to a home target drawn afresh for each
decision (uniform jitter around ``HOME_POS``), waits a random dwell of 0 or 1 policy calls, then
reads the next button from the env's privileged program and progress, presses it and returns.
The home target, the dwell and the approach do not depend on progress, so the arm's pose at a
decision frame reveals nothing about how many presses were made. Two details make that hold for
the first decision too (which starts from ManiSkill's rest pose, not from a button): every return
ends with the same short descent onto the home target, and the expert decides only once the arm
and the fingers have settled (privileged joint velocities), so the residual tracking error and
the closing gripper carry no trace of where the arm came from.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np
import torch

from recast_rl.envs.experts.base import GRIPPER_CLOSED, move_toward, unwrap
from recast_rl.envs.tasks.button_base import (
    CAP_REST_TOP,
    EXPERT_MAX_DWELL_CALLS,
    HOME_JITTER_XY,  # uniform +- jitter of the home target, drawn per decision
    HOME_JITTER_Z,
    PRE_HOME_LIFT,  # every return to home ends with the same short descent from this height above it
    PRESS_THRESHOLD,
    ButtonTaskEnv,
)

HOME_TOLERANCE = 0.001  # m: at home when the TCP is this close to the home target ...
SETTLE_QVEL = 0.05  # rad/s: ... and every joint (fingers included) is slower than this
APPROACH_CLEARANCE = 0.015  # fingertip height above the cap top before descending
APPROACH_TOLERANCE = 0.006
PRESS_OVERSHOOT = 0.004  # aim this far past the press threshold: 8 + 4 mm = the cap's full travel (housing stop)
PRESS_HOLD_STEPS = 2  # control steps held at the bottom after the press registers, before rising
MOVE_GAIN = 1.5  # proportional gain of the TCP position servo
DWELL_PROBABILITY = 0.5  # chance of a dwell of one policy call before a press


class Phase(enum.IntEnum):
    PRE_HOME = 0  # above the home target
    TO_HOME = 1  # down onto it, then settle
    DWELL = 2
    APPROACH = 3
    PRESS = 4
    RISE = 5
    HOLD = 6  # program done: stay at home


class ButtonExpert:
    """Expert for every :class:`ButtonTaskEnv`. Interface: :class:`recast_rl.envs.experts.base.Expert`.

    After each :meth:`act`, ``decision_frame`` ``[E]`` is True where that step's observation was the
    one the expert chose its next press from (used by the memory tests).
    """

    #: how far past the registration depth the press aims (m), and how long it stays down after the press
    #: registers (control steps): a robust press, so an imitation that undershoots by a few mm still registers
    press_overshoot: float = PRESS_OVERSHOOT
    press_hold_steps: int = PRESS_HOLD_STEPS
    #: the dwell at home before each press: uniform over 0 .. max_dwell_calls policy calls
    max_dwell_calls: int = EXPERT_MAX_DWELL_CALLS

    def __init__(self) -> None:
        self._rng = np.random.default_rng()
        self.decision_frame = torch.zeros(0, dtype=torch.bool)

    def reset(self, env: Any, seed: int | None = None) -> None:
        base = self._check(env)
        self._rng = np.random.default_rng(seed)
        e = base.num_envs
        self._phase = [Phase.PRE_HOME] * e
        self._home = [self._draw_home(base) for _ in range(e)]
        self._dwell_left = [0] * e
        self._target_button = [-1] * e
        self._presses_at_start = [0] * e
        self._hold_left = [0] * e
        self.decision_frame = torch.zeros(e, dtype=torch.bool)

    def _draw_dwell(self, chunk_size: int) -> int:
        """Env steps to wait at home before the next press: a uniform number of calls in 0 .. max_dwell_calls."""
        if self.max_dwell_calls == 1:  # the default's own draw (demo stores stay as they were)
            return chunk_size if self._rng.random() < DWELL_PROBABILITY else 0
        return chunk_size * int(self._rng.integers(0, self.max_dwell_calls + 1))

    def _check(self, env: Any) -> ButtonTaskEnv:
        base = unwrap(env)
        if not isinstance(base, ButtonTaskEnv):
            raise TypeError(f"ButtonExpert drives ButtonTaskEnv tasks, got {type(base).__name__}")
        return base

    def _draw_home(self, base: ButtonTaskEnv) -> np.ndarray:
        jitter = self._rng.uniform(-1, 1, size=3) * np.array([HOME_JITTER_XY, HOME_JITTER_XY, HOME_JITTER_Z])
        return np.asarray(base.home_tcp_pos) + jitter

    def act(self, env: Any) -> torch.Tensor:
        base = self._check(env)
        targets = self.tcp_targets(base)  # [E, 3]
        tcp_t = base.agent.tcp.pose.p.cpu().float()  # [E, 3]
        xyz = move_toward(tcp_t, torch.from_numpy(targets).float(), MOVE_GAIN)  # [E, 3]
        gripper = torch.full((base.num_envs, 1), GRIPPER_CLOSED)
        return torch.cat([xyz, gripper], dim=-1).to(base.device)

    def tcp_targets(self, base: ButtonTaskEnv) -> np.ndarray:
        """Advance each env's phase and return where its TCP should go next ``[E, 3]`` (world frame).

        The phase machine is robot-agnostic; :meth:`act` turns the targets into the Panda's
        ``pd_ee_delta_pos`` actions, robot-specific experts into their own commands.
        """
        if len(self._phase) != base.num_envs:
            raise RuntimeError("call expert.reset(env, seed) after env.reset before act()")
        tcp = base.agent.tcp.pose.p.cpu().numpy()  # [E, 3]
        tip_offset = base.TCP_TIP_OFFSET
        ready = base.ready_for_presses().cpu().numpy()  # [E]
        progress = base.progress.cpu().numpy()
        length = base.program_length.cpu().numpy()
        presses = base.num_presses.cpu().numpy()
        buttons = base.button_positions.cpu().numpy()  # [E, N, 3]
        settled = (base.agent.robot.get_qvel().abs().amax(-1) < SETTLE_QVEL).cpu().numpy()  # [E]
        targets = np.zeros((base.num_envs, 3))
        decision = np.zeros(base.num_envs, dtype=bool)
        for i in range(base.num_envs):
            approach = np.zeros(3)
            b = self._target_button[i]
            if b >= 0:
                approach = buttons[i, b].copy()
                approach[2] = CAP_REST_TOP + APPROACH_CLEARANCE + tip_offset
            phase = self._phase[i]
            pre_home = self._home[i] + np.array([0.0, 0.0, PRE_HOME_LIFT])
            if phase == Phase.PRE_HOME and np.linalg.norm(tcp[i] - pre_home) < APPROACH_TOLERANCE:
                phase = Phase.TO_HOME
            home_err = np.linalg.norm(tcp[i] - self._home[i])
            if phase == Phase.TO_HOME and ready[i] and settled[i] and home_err < HOME_TOLERANCE:
                phase = Phase.DWELL
                self._dwell_left[i] = self._draw_dwell(base.chunk_size)
            if phase == Phase.DWELL:
                if self._dwell_left[i] > 0:
                    self._dwell_left[i] -= 1
                else:
                    decision[i] = True
                    if progress[i] >= length[i]:
                        phase = Phase.HOLD
                    else:
                        b = int(base.next_button()[i])
                        self._target_button[i] = b
                        self._presses_at_start[i] = int(presses[i])
                        self._hold_left[i] = self.press_hold_steps
                        approach = buttons[i, b].copy()
                        approach[2] = CAP_REST_TOP + APPROACH_CLEARANCE + tip_offset
                        phase = Phase.APPROACH
            if phase == Phase.APPROACH and np.linalg.norm(tcp[i] - approach) < APPROACH_TOLERANCE:
                phase = Phase.PRESS
            if phase == Phase.PRESS and presses[i] > self._presses_at_start[i]:
                if self._hold_left[i] > 0:
                    self._hold_left[i] -= 1
                else:
                    phase = Phase.RISE
            if phase == Phase.RISE and tcp[i, 2] > approach[2] - APPROACH_TOLERANCE:
                phase = Phase.PRE_HOME
                self._home[i] = self._draw_home(base)
                self._target_button[i] = -1
            self._phase[i] = phase
            if phase == Phase.PRE_HOME:
                targets[i] = pre_home
            elif phase in (Phase.TO_HOME, Phase.DWELL, Phase.HOLD):
                targets[i] = self._home[i]
            elif phase == Phase.PRESS:
                targets[i] = approach
                targets[i, 2] = CAP_REST_TOP - PRESS_THRESHOLD - self.press_overshoot + tip_offset
            else:  # APPROACH, RISE
                targets[i] = approach
        self.decision_frame = torch.from_numpy(decision)
        return targets
