"""Shared base of the button memory tasks: momentary buttons, press logic, the observation whitelist.

Buttons. Each button is a static-looking kinematic base (with collision) and a *visual-only* cap
whose depression is computed from the TCP position every control step: when the fingertip is
over the cap footprint and below the cap's rest top, the cap is drawn pushed down by that much
(at most ``CAP_TRAVEL``, where the fingers meet the base's collision box). A press registers when
the depression reaches ``PRESS_THRESHOLD`` while the button is armed; it re-arms once the depression
falls to ``REARM_THRESHOLD`` (hysteresis, so one push is one press). The cap "springs back" because
its depression follows the fingertip. This is deterministic on the CPU simulator, needs no joint
drives or contact tuning, and behaves the same on the GPU simulator.

Observation whitelist (``obs_mode="state"`` and :meth:`ButtonTaskEnv.memory_task_state`):
robot joint positions (incl. the two finger joints = gripper state), TCP position, button
positions and colours, the instruction (program one-hot) and task-specific visible cues. Never
joint velocities, step counts, timers, press counts, armed flags or progress. ManiSkill's default
agent observation (qpos, qvel, controller state) is replaced by qpos only.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import sapien
import torch
from mani_skill.agents.robots import Panda
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs import Pose

from recast_rl.envs.cpu_controller import CpuPanda
from recast_rl.envs.hooks import TaskHooks, whitelist_method
from recast_rl.envs.tasks.programs import MAX_PROGRAM_LENGTH, PALETTE, validate_colors

logger = logging.getLogger(__name__)

# --- geometry (metres, world frame; table top at z = 0, robot base at x = -0.615) -----------------
ROBOT_BASE_POS = (-0.615, 0.0, 0.0)
BASE_HALF_SIZE = (0.025, 0.025, 0.010)  # button housing, has collision
CAP_HALF_SIZE = (0.018, 0.018, 0.006)  # visual-only cap on top of the housing
CAP_TRAVEL = 2 * CAP_HALF_SIZE[2]  # cap top can sink to the housing top
CAP_REST_TOP = 2 * BASE_HALF_SIZE[2] + 2 * CAP_HALF_SIZE[2]  # z of the cap top when released
PRESS_THRESHOLD = 0.008  # depression (m) at which an armed button registers a press
REARM_THRESHOLD = 0.003  # depression (m) at or below which a button re-arms
FOOTPRINT_MARGIN = 0.005  # fingertip counts as over the cap within this xy margin of its edge
TCP_TIP_OFFSET = 0.009  # fingertip bottom lies this far below panda_hand_tcp (measured on the table)
BUTTON_ROW_X = 0.05  # buttons sit in a row in front of home
BUTTON_SPACING = 0.07  # centre-to-centre distance along y
BUTTON_POS_JITTER = 0.01  # uniform +- xy jitter of each button, per episode
HOME_CLEARANCE = 0.05  # fingertip height above the cap tops at the home pose
HOME_POS = (0.0, 0.0, CAP_REST_TOP + HOME_CLEARANCE + TCP_TIP_OFFSET)  # nominal home TCP position
HOME_JITTER_XY = 0.015  # the expert's home targets lie within +- this of HOME_POS in x and y ...
HOME_JITTER_Z = 0.015  # ... and in z; every return reaches its target from PRE_HOME_LIFT above it
PRE_HOME_LIFT = 0.015
# the oracle's "back home" region (privileged_progress): the TCP within HOME_RETURN_RADIUS in xy of the nominal
# home and no lower than HOME_RETURN_BELOW under it. Every expert return passes through it before its next decision
# (its pre-home point lies at or above the nominal home, within the jitter in xy); the buttons lie >= 0.04 m away in
# xy and are approached from 0.035 m below home, so the middle of the way between home and a button lies outside it
HOME_RETURN_RADIUS = 0.025
HOME_RETURN_BELOW = 0.01
HIDDEN_Z = -1.0  # z where objects not in the scene right now are parked (under the table)
CAMERA_EYE = (0.25, 0.0, 0.22)  # base camera: in front of the row, looking back at the buttons and the arm
CAMERA_TARGET = (-0.02, 0.0, 0.03)

PRIVILEGED_PROGRESS_FIELD = "privileged_progress"  # task_state field of the oracle arm's env only

DEFAULT_COLORS = ("orange", "blue")  # the buttons of ButtonSequence / ButtonCount unless ``colors=`` says otherwise

# --- timing (policy calls of H env steps) --------------------------------------------------------
DEFAULT_CHUNK_SIZE = 8
HOLD_CALLS = 2  # success needs this many policy calls without a press after the program
EXPERT_STARTUP_CALLS = 2  # rest pose -> home (measured: ~15 steps)
EXPERT_MAX_DWELL_CALLS = 1  # random dwell at home before each press: 0 or 1 call
EXPERT_PRESS_CYCLE_CALLS = 2  # home -> press -> home
EPISODE_LIMIT_FACTOR = 1.5  # episode limit = this x the expert's longest episode

# --- reward --------------------------------------------------------------------------------------
REWARD_PER_PRESS = 1.0
REWARD_REACH_SCALE = 10.0  # tanh scale of the reaching term (1/m)
REWARD_REACH_WEIGHT = 0.5  # weight of the reaching term (below one press)
REWARD_SUCCESS = 5.0
REWARD_FAIL = -1.0


def _memory_task_instructions(env: ButtonTaskEnv) -> list[str]:
    return env.get_instructions()


def expert_max_calls(num_presses: int, startup_calls: int = EXPERT_STARTUP_CALLS) -> int:
    """The expert's longest episode in policy calls: startup, then per press dwell + cycle, then the hold."""
    return startup_calls + num_presses * (EXPERT_MAX_DWELL_CALLS + EXPERT_PRESS_CYCLE_CALLS) + HOLD_CALLS


def episode_limit_steps(
    num_presses: int, chunk_size: int = DEFAULT_CHUNK_SIZE, startup_calls: int = EXPERT_STARTUP_CALLS
) -> int:
    """Episode limit in env steps: ``EPISODE_LIMIT_FACTOR`` x the expert's longest episode, whole calls."""
    return math.ceil(EPISODE_LIMIT_FACTOR * expert_max_calls(num_presses, startup_calls)) * chunk_size


class ButtonTaskEnv(BaseEnv):
    """Base of the button tasks. Subclasses choose each episode's program (:meth:`_choose_programs`).

    Args:
        colors: button colours, one button each (2 or 3 of ``PALETTE``).
        privileged_progress: append the one-hot of the correct presses so far and whether the arm is on its
            way back from the last of them (:attr:`returning`) to the task state (the oracle arm's upper bound,
            ``EnvConfig.privileged_progress``); a leak, so off everywhere else.
        program_in_state: observe the program one-hot in the task state (``"program"``, the default); false
            leaves it out, so the instruction text is the policy's only description of the program.
        chunk_size: the policy's action-chunk length H; the success hold is ``HOLD_CALLS * H`` steps.
        robot_init_qpos_noise: std of the rest-pose joint noise (ManiSkill's table scene).
    """

    SUPPORTED_ROBOTS: ClassVar[list[str]] = ["panda"]
    #: the hold (and RememberColor's cue) is counted in policy calls: the env factory passes
    #: ``chunk_size=EnvConfig.chunk_size`` (:func:`recast_rl.envs.factory.task_kwargs`)
    TIMED_IN_POLICY_CALLS: ClassVar[bool] = True
    agent: Panda
    #: where the robot's base stands (world frame); robot subclasses move it so the row is within reach
    ROBOT_BASE_POSE: ClassVar[tuple[float, ...]] = ROBOT_BASE_POS
    #: fingertip bottom below the robot's TCP when pressing (m); robot subclasses measure their own
    TCP_TIP_OFFSET: ClassVar[float] = TCP_TIP_OFFSET

    #: fields of :meth:`proprio_state`, in order: qpos [9] (7 arm joints + 2 fingers), tcp_pos [3]
    PROPRIO_FIELDS: ClassVar[tuple[str, ...]] = ("qpos", "tcp_pos")
    #: fields of :meth:`memory_task_state`, in order (widths: :meth:`task_state_layout`)
    TASK_STATE_FIELDS: ClassVar[tuple[str, ...]] = ("button_pos", "button_color", "program")

    def __init__(
        self,
        *args: Any,
        colors: Sequence[str] = DEFAULT_COLORS,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        robot_uids: str = "panda",
        robot_init_qpos_noise: float = 0.02,
        privileged_progress: bool = False,
        program_in_state: bool = True,
        **kwargs: Any,
    ) -> None:
        if not isinstance(privileged_progress, bool):
            raise ValueError(f"privileged_progress={privileged_progress!r} is invalid: expected true or false")
        if not isinstance(program_in_state, bool):
            raise ValueError(f"program_in_state={program_in_state!r} is invalid: expected true or false")
        self.privileged_progress = privileged_progress
        if not program_in_state:  # the instruction text is then the only description of the program
            self.TASK_STATE_FIELDS = tuple(f for f in self.TASK_STATE_FIELDS if f != "program")
        if privileged_progress:  # the oracle arm's env: progress is a leak the whitelist forbids everywhere else
            self.TASK_STATE_FIELDS = (*self.TASK_STATE_FIELDS, PRIVILEGED_PROGRESS_FIELD)
        self.colors = validate_colors(colors)
        if not 2 <= len(self.colors) <= 3:
            raise ValueError(f"colors must name 2 or 3 buttons, got {len(self.colors)}: {self.colors}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.chunk_size = int(chunk_size)
        self.hold_steps = HOLD_CALLS * self.chunk_size
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.num_buttons = len(self.colors)
        kwargs.setdefault("control_mode", "pd_ee_delta_pos")
        self._instructions: list[str] = []
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # --- scene -----------------------------------------------------------------------------------
    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        pose = sapien_utils.look_at(eye=CAMERA_EYE, target=CAMERA_TARGET)
        return [CameraConfig("base_camera", pose=pose, width=128, height=128, fov=np.pi / 2, near=0.01, far=100)]

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        pose = sapien_utils.look_at([0.5, 0.5, 0.5], [0.0, 0.0, 0.05])
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1, near=0.01, far=100)

    def _load_agent(self, options: dict) -> None:
        # "panda" builds CpuPanda: the same robot, its pd_ee_delta_pos faster on the CPU simulator
        # (recast_rl.envs.cpu_controller). ManiSkill takes an agent class in place of a uid; robot_uids is the
        # uid again right after, for everything that reads it (the table scene's rest pose).
        robot_uids = self.robot_uids
        if robot_uids == "panda":
            self.robot_uids = CpuPanda
        try:
            super()._load_agent(options, sapien.Pose(p=list(self.ROBOT_BASE_POSE)))
        finally:
            self.robot_uids = robot_uids

    def _load_scene(self, options: dict) -> None:
        self.table_scene = TableSceneBuilder(env=self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        self.button_bases = []
        self.button_caps = []
        housing = sapien.render.RenderMaterial(base_color=[0.3, 0.3, 0.3, 1.0])
        for i, color in enumerate(self.colors):
            builder = self.scene.create_actor_builder()
            builder.add_box_collision(half_size=BASE_HALF_SIZE)
            builder.add_box_visual(half_size=BASE_HALF_SIZE, material=housing)
            builder.initial_pose = sapien.Pose(p=[0.0, i * BUTTON_SPACING, BASE_HALF_SIZE[2]])
            self.button_bases.append(builder.build_kinematic(name=f"button_base_{color}"))
            builder = self.scene.create_actor_builder()
            builder.add_box_visual(
                half_size=CAP_HALF_SIZE, material=sapien.render.RenderMaterial(base_color=list(PALETTE[color]))
            )
            builder.initial_pose = sapien.Pose(p=[0.0, i * BUTTON_SPACING, CAP_REST_TOP - CAP_HALF_SIZE[2]])
            self.button_caps.append(builder.build_kinematic(name=f"button_cap_{color}"))
        self._load_task_objects()
        # one-hot colour of each button over the palette  [N, P]
        palette = list(PALETTE)
        self._button_color_onehot = torch.zeros(self.num_buttons, len(palette), device=self.device)
        for i, color in enumerate(self.colors):
            self._button_color_onehot[i, palette.index(color)] = 1.0

    def _load_task_objects(self) -> None:
        """Hook: subclasses build extra objects (e.g. a cue) here."""

    # --- episodes --------------------------------------------------------------------------------
    def _choose_programs(self, env_idx: torch.Tensor, options: dict) -> list[tuple[str, ...]]:
        """One program per reset env (colour names). Subclasses implement."""
        raise NotImplementedError

    def _instruction_for(self, program: tuple[str, ...]) -> str:
        """Instruction text of one program. Subclasses implement."""
        raise NotImplementedError

    def _ensure_task_buffers(self) -> None:
        if getattr(self, "_program", None) is not None:
            return
        e, n = self.num_envs, self.num_buttons
        with torch.device(self.device):
            self._program = torch.full((e, MAX_PROGRAM_LENGTH), -1, dtype=torch.long)  # [E, L], -1 = pad
            self._program_len = torch.zeros(e, dtype=torch.long)  # [E]
            self._progress = torch.zeros(e, dtype=torch.long)  # [E] correct presses so far
            self._num_presses = torch.zeros(e, dtype=torch.long)  # [E] all registered presses
            self._failed = torch.zeros(e, dtype=torch.bool)  # [E] == _wrong_press | _extra_press
            self._wrong_press = torch.zeros(e, dtype=torch.bool)  # [E] failed on a press other than the next one
            self._extra_press = torch.zeros(e, dtype=torch.bool)  # [E] failed on a press after the program
            self._armed = torch.ones(e, n, dtype=torch.bool)  # [E, N]
            self._steps_since_press = torch.zeros(e, dtype=torch.long)  # [E]
            self._returning = torch.zeros(e, dtype=torch.bool)  # [E] correct press made, not back home since
            self._pressed_now = torch.zeros(e, n, dtype=torch.bool)  # [E, N] registered this step
            self._button_pos = torch.zeros(e, n, 3)  # [E, N, 3] housing centre on the table
            # [E, N] the depression each cap is drawn at; NaN: not drawn since the env's reset (draw it)
            self._cap_depression = torch.full((e, n), math.nan)
            self._program_onehot = torch.zeros(e, MAX_PROGRAM_LENGTH * n)  # [E, L*N] the program, for the obs
        self._instructions = [""] * e

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        self._ensure_task_buffers()
        with torch.device(self.device):
            b = len(env_idx)
            self.table_scene.initialize(env_idx)
            # button layout: a random permutation of the row slots, plus xy jitter  [b, N, 3]
            slots_y = (torch.arange(self.num_buttons) - (self.num_buttons - 1) / 2) * BUTTON_SPACING
            perm = torch.argsort(torch.rand(b, self.num_buttons), dim=1)
            pos = torch.zeros(b, self.num_buttons, 3)
            pos[..., 0] = BUTTON_ROW_X
            pos[..., 1] = slots_y[perm]
            pos[..., :2] += (torch.rand(b, self.num_buttons, 2) * 2 - 1) * BUTTON_POS_JITTER
            self._button_pos[env_idx] = pos
            programs = self._choose_programs(env_idx, options)
            if len(programs) != b:
                raise RuntimeError(f"_choose_programs returned {len(programs)} programs for {b} envs")
            for row, program in zip(env_idx.tolist(), programs, strict=True):
                idx = [self.colors.index(c) for c in program]
                self._program[row] = -1
                self._program[row, : len(idx)] = torch.tensor(idx)
                self._program_len[row] = len(idx)
                self._instructions[row] = self._instruction_for(program)
            presses = self._program[env_idx]  # [b, L] button index of each press, -1 = pad
            onehot = torch.zeros(b, MAX_PROGRAM_LENGTH, self.num_buttons)
            onehot[presses >= 0] = torch.nn.functional.one_hot(presses[presses >= 0], self.num_buttons).float()
            self._program_onehot[env_idx] = onehot.reshape(b, -1)
            self._progress[env_idx] = 0
            self._num_presses[env_idx] = 0
            self._failed[env_idx] = False
            self._wrong_press[env_idx] = False
            self._extra_press[env_idx] = False
            self._armed[env_idx] = True
            self._pressed_now[env_idx] = False
            self._steps_since_press[env_idx] = 0
            self._returning[env_idx] = False
            for i in range(self.num_buttons):
                p = self._button_pos[:, i].clone()  # [E, 3]
                p[:, 2] = BASE_HALF_SIZE[2]
                self.button_bases[i].set_pose(Pose.create_from_pq(p=p))
            self._cap_depression[env_idx] = math.nan  # the buttons moved: draw their caps again
            self._update_caps(torch.zeros(self.num_envs, self.num_buttons))
            self._initialize_task_objects(env_idx, options)
            logger.debug("reset envs %s with programs %s", env_idx.tolist(), programs)

    def _initialize_task_objects(self, env_idx: torch.Tensor, options: dict) -> None:
        """Hook: subclasses place their extra objects here."""

    # --- buttons ---------------------------------------------------------------------------------
    def button_depression(self) -> torch.Tensor:
        """How far each cap is pushed down by the fingertip ``[E, N]`` (m, in [0, CAP_TRAVEL])."""
        tcp = self.agent.tcp.pose.p  # [E, 3]
        d = tcp[:, None, :2] - self._button_pos[..., :2]  # [E, N, 2]
        over = (d.abs() <= CAP_HALF_SIZE[0] + FOOTPRINT_MARGIN).all(-1)  # [E, N]
        tip_z = tcp[:, 2:3] - self.TCP_TIP_OFFSET  # [E, 1]
        depth = (CAP_REST_TOP - tip_z).clamp(0.0, CAP_TRAVEL)  # [E, 1]
        return torch.where(over, depth, torch.zeros_like(depth))

    def _update_caps(self, depression: torch.Tensor) -> None:
        """Draw each cap at ``depression`` ``[E, N]``; a cap already drawn there in every env is left alone
        (caps are visual-only, so only rendering sees them, and most steps press nothing)."""
        moved = (depression != self._cap_depression).any(0)  # [N]; NaN (not drawn yet) != anything
        self._cap_depression = depression.clone()
        for i in moved.nonzero()[:, 0].tolist():
            p = self._button_pos[:, i].clone()  # [E, 3]
            p[:, 2] = CAP_REST_TOP - CAP_HALF_SIZE[2] - depression[:, i]
            self.button_caps[i].set_pose(Pose.create_from_pq(p=p))

    def _after_control_step(self) -> None:
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()
        depression = self.button_depression()  # [E, N]
        pressed = self._armed & (depression >= PRESS_THRESHOLD)  # [E, N]
        self._armed = (self._armed & ~pressed) | (depression <= REARM_THRESHOLD)
        self._pressed_now = pressed
        any_press = pressed.any(-1)  # [E]
        button = pressed.long().argmax(-1)  # [E]
        done = self._progress >= self._program_len
        expected = self._program.gather(1, self._progress.clamp(max=MAX_PROGRAM_LENGTH - 1)[:, None])[:, 0]
        correct = any_press & ~done & (button == expected) & ~self._failed
        failing = any_press & ~correct & ~self._failed  # [E] the press that ends the episode as a failure
        self._wrong_press |= failing & ~done
        self._extra_press |= failing & done
        self._failed |= failing
        self._progress += correct.long()
        self._num_presses += any_press.long()
        self._steps_since_press = torch.where(any_press, 0, self._steps_since_press + 1)
        if self.privileged_progress:  # only the oracle's env observes it
            self._returning = (self._returning & ~self.tcp_at_home()) | correct
        self._update_caps(depression)
        if self.gpu_sim_enabled:
            self.scene._gpu_apply_all()

    # --- privileged state (experts, tests; never in the observation) ------------------------------
    @property
    def program(self) -> torch.Tensor:
        """Button index of each press of the program ``[E, MAX_PROGRAM_LENGTH]`` (-1 = padding)."""
        return self._program

    @property
    def program_length(self) -> torch.Tensor:
        """``[E]``"""
        return self._program_len

    @property
    def progress(self) -> torch.Tensor:
        """Correct presses so far ``[E]``."""
        return self._progress

    @property
    def num_presses(self) -> torch.Tensor:
        """All registered presses so far ``[E]``."""
        return self._num_presses

    def next_button(self) -> torch.Tensor:
        """Index of the button the program asks for next ``[E]`` (-1 once the program is complete)."""
        nxt = self._program.gather(1, self._progress.clamp(max=MAX_PROGRAM_LENGTH - 1)[:, None])[:, 0]
        return torch.where(self._progress >= self._program_len, -1, nxt)

    def ready_for_presses(self) -> torch.Tensor:
        """Whether the arm takes commands now ``[E]`` (False during a task's frozen cue phase)."""
        return torch.ones(self.num_envs, dtype=torch.bool, device=self.device)

    @property
    def button_positions(self) -> torch.Tensor:
        """Housing centre of each button ``[E, N, 3]`` (z = 0: on the table)."""
        return self._button_pos

    @property
    def pressed_this_step(self) -> torch.Tensor:
        """Buttons that registered a press in the last step ``[E, N]``."""
        return self._pressed_now

    def tcp_at_home(self) -> torch.Tensor:
        """Whether the TCP is in the home region ``[E]`` (``HOME_RETURN_RADIUS``, ``HOME_RETURN_BELOW``)."""
        tcp = self.agent.tcp.pose.p  # [E, 3]
        home = torch.tensor(self.home_tcp_pos, device=tcp.device, dtype=tcp.dtype)  # [3]
        near = torch.linalg.norm(tcp[:, :2] - home[:2], dim=-1) <= HOME_RETURN_RADIUS  # [E]
        return near & (tcp[:, 2] >= home[2] - HOME_RETURN_BELOW)

    @property
    def returning(self) -> torch.Tensor:
        """Whether a correct press was made and the TCP has not been in the home region since ``[E]``
        (tracked only with ``privileged_progress=True``; always False otherwise)."""
        return self._returning

    # --- evaluation ------------------------------------------------------------------------------
    def program_complete(self) -> torch.Tensor:
        """``[E]`` all presses done, no failure (the hold may still be running). Privileged: kept out of
        ``evaluate()`` (nothing an evaluator needs: success follows it after the hold)."""
        return (self._progress >= self._program_len) & ~self._failed

    def evaluate(self) -> dict[str, torch.Tensor]:
        """Episode outcome and progress, for evaluation only (no policy input reads them).

        Returns ``[E]`` tensors: ``success`` (program done, then the hold), ``fail`` (a wrong or extra
        press; terminates), its two kinds ``wrong_press`` (a press of another button than the program's
        next one, program incomplete) and ``extra_press`` (any press after the program was complete),
        ``fail == wrong_press | extra_press``, latched until the env's next reset; and ``progress``
        (int64, correct presses so far). An episode that ends truncated with neither success nor fail
        is a timeout: the evaluator infers it, there is no flag.
        """
        success = self.program_complete() & (self._steps_since_press >= self.hold_steps)
        return {
            "success": success,
            "fail": self._failed.clone(),
            "wrong_press": self._wrong_press.clone(),
            "extra_press": self._extra_press.clone(),
            "progress": self._progress.clone(),
        }

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        frac = self._progress.float() / self._program_len.clamp(min=1).float()  # [E]
        nxt = self._program.gather(1, self._progress.clamp(max=MAX_PROGRAM_LENGTH - 1)[:, None])[:, 0]
        target = self._button_pos[torch.arange(self.num_envs, device=self.device), nxt.clamp(min=0)]  # [E, 3]
        dist = torch.linalg.norm(self.agent.tcp.pose.p[:, :2] - target[:, :2], dim=-1)  # [E]
        reach = (1 - torch.tanh(REWARD_REACH_SCALE * dist)) * ~self.program_complete()
        reward = REWARD_PER_PRESS * frac * self._program_len.float() + REWARD_REACH_WEIGHT * reach
        reward = torch.where(info["success"], torch.full_like(reward, REWARD_SUCCESS), reward)
        return torch.where(info["fail"], torch.full_like(reward, REWARD_FAIL), reward)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs, action, info) / REWARD_SUCCESS

    # --- observation whitelist -------------------------------------------------------------------
    def _get_obs_agent(self) -> dict[str, torch.Tensor]:
        # ManiSkill's default adds qvel and controller state: velocities reveal the motion phase.
        return {"qpos": self.agent.robot.get_qpos()}

    def _get_obs_extra(self, info: dict) -> dict[str, torch.Tensor]:
        return {"tcp_pos": self.agent.tcp.pose.p, **self._task_state_dict()}

    def _task_fields(self) -> dict[str, torch.Tensor]:
        """Every candidate task field ``name -> [E, w]``; only ``TASK_STATE_FIELDS`` reach the observation."""
        e = self.num_envs
        return {
            "button_pos": self._button_pos[..., :2].reshape(e, -1),  # [E, N*2]
            "button_color": self._button_color_onehot.expand(e, -1, -1).reshape(e, -1),  # [E, N*P]
            "program": self._program_onehot.clone(),  # [E, L*N] (one-hot of each press; built at reset)
            # privileged (``privileged_progress=True`` only): correct presses so far, one-hot [E, L+1], then
            # whether the arm is on its way back from the last of them [E, 1] (on a repeated press, progress alone
            # does not say whether the arm goes to the button or comes back from it)
            PRIVILEGED_PROGRESS_FIELD: torch.cat([torch.nn.functional.one_hot(
                self._progress.clamp(max=MAX_PROGRAM_LENGTH).to(self.device), MAX_PROGRAM_LENGTH + 1).float(),
                self._returning[:, None].float()], dim=-1),
        }

    def _task_state_dict(self) -> dict[str, torch.Tensor]:
        fields = self._task_fields()
        missing = [k for k in self.TASK_STATE_FIELDS if k not in fields]
        if missing:
            raise KeyError(f"TASK_STATE_FIELDS names {missing}, not computed by _task_fields ({sorted(fields)})")
        return {k: fields[k] for k in self.TASK_STATE_FIELDS}

    def memory_task_state(self) -> torch.Tensor:
        """Whitelisted task observation ``[E, S]`` (fields: ``TASK_STATE_FIELDS``, widths: ``task_state_layout``)."""
        return torch.cat(list(self._task_state_dict().values()), dim=-1)

    def task_state_layout(self) -> list[tuple[str, int]]:
        """``(field, width)`` of each block of :meth:`memory_task_state`, in order."""
        return [(k, v.shape[-1]) for k, v in self._task_state_dict().items()]

    def proprio_state(self) -> torch.Tensor:
        """Whitelisted proprioception ``[E, 12]``: qpos (7 arm joints, 2 fingers) then TCP position."""
        return torch.cat([self.agent.robot.get_qpos(), self.agent.tcp.pose.p], dim=-1)

    @property
    def home_tcp_pos(self) -> tuple[float, float, float]:
        """Nominal home TCP position: the fingertip ``HOME_CLEARANCE`` above the cap tops at the row's centre."""
        return (HOME_POS[0], HOME_POS[1], CAP_REST_TOP + HOME_CLEARANCE + self.TCP_TIP_OFFSET)

    def get_instructions(self) -> list[str]:
        """Instruction text of each env's current episode ``[E]``."""
        return list(self._instructions)


MEMORY_TASK_HOOKS = TaskHooks(task_state=whitelist_method("memory_task_state"), instruction=_memory_task_instructions)
