"""RememberColor-v1: a colour cue shown only at the start decides which button to press."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import sapien
import torch
from mani_skill.utils import common
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Pose

from recast_rl.envs.hooks import register_task_hooks
from recast_rl.envs.tasks.button_base import (
    DEFAULT_CHUNK_SIZE,
    EXPERT_STARTUP_CALLS,
    HIDDEN_Z,
    MEMORY_TASK_HOOKS,
    ButtonTaskEnv,
    episode_limit_steps,
)
from recast_rl.envs.tasks.ceiling import cue_ceiling, sequence_ceiling
from recast_rl.envs.tasks.programs import PALETTE

CUE_CALLS = 1  # the cue is visible for this many policy calls (CUE_CALLS * H env steps)
CUE_POS = (0.13, 0.0, 0.06)  # where the cue light floats, behind the button row
CUE_HALF_SIZE = (0.02, 0.02, 0.02)
CUE_HOLD_GRIPPER = -1.0  # gripper command (closed) while the arm is held during the cue
INSTRUCTION = "press the button of the colour shown at the start"
REMEMBER_COLOR_COLORS = ("orange", "blue", "green")  # the buttons unless ``colors=`` says otherwise


def remember_color_limit_steps(chunk_size: int = DEFAULT_CHUNK_SIZE) -> int:
    """Episode limit: one press, with the cue phase added to the expert's startup."""
    return episode_limit_steps(1, chunk_size, startup_calls=EXPERT_STARTUP_CALLS + CUE_CALLS)


@register_env("RememberColor-v1", max_episode_steps=remember_color_limit_steps())
class RememberColorEnv(ButtonTaskEnv):
    """
    **Task Description:**
    Three coloured momentary buttons sit in a row in front of the Panda arm. During the first
    ``CUE_CALLS`` policy calls (``CUE_CALLS * chunk_size`` env steps) a floating cube shows one of
    the button colours, and the observation carries that colour as a one-hot ``cue``; the arm is
    held still meanwhile (actions are replaced by "stay, gripper closed"), so nothing the policy
    does during the cue can carry it forward. Then the cue disappears (the ``cue`` field becomes
    zeros) and the robot must press the button of the cued colour once, and stop.

    **Randomizations:**
    - the cue colour is uniform over the buttons
    - the buttons' order along the row is a random permutation (independent of the cue); each
      button gets +-1 cm xy jitter
    - the robot's rest joint positions get N(0, 0.02) noise (ManiSkill's table scene)

    **Success Conditions:**
    - one press of the cued button, then no press for ``HOLD_CALLS * chunk_size`` env steps
    - any other press ends the episode as a failure (``fail``)

    Args:
        colors: the buttons (default orange, blue, green).
        cue: fix the cued colour (``None``: uniform); ``reset(options={"cue": ...})`` for one reset.
        chunk_size: the policy's H (the cue lasts ``CUE_CALLS * H`` steps, the hold ``2 H``).
    """

    TASK_STATE_FIELDS: ClassVar[tuple[str, ...]] = ("button_pos", "button_color", "cue")

    def __init__(
        self,
        *args: Any,
        colors: Sequence[str] = REMEMBER_COLOR_COLORS,
        cue: str | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        **kwargs: Any,
    ) -> None:
        if cue is not None and cue not in colors:
            raise ValueError(f"unknown cue colour {cue!r}; valid colours for this env: {list(colors)}")
        self._fixed_cue = cue
        self.cue_steps = CUE_CALLS * chunk_size
        super().__init__(*args, colors=colors, chunk_size=chunk_size, **kwargs)

    def _load_task_objects(self) -> None:
        self.cue_lights = []
        for color in self.colors:
            builder = self.scene.create_actor_builder()
            builder.add_box_visual(
                half_size=CUE_HALF_SIZE, material=sapien.render.RenderMaterial(base_color=list(PALETTE[color]))
            )
            builder.initial_pose = sapien.Pose(p=[CUE_POS[0], CUE_POS[1], HIDDEN_Z])
            self.cue_lights.append(builder.build_kinematic(name=f"cue_{color}"))

    def _choose_programs(self, env_idx: torch.Tensor, options: dict) -> list[tuple[str, ...]]:
        cue = options.get("cue", self._fixed_cue)
        if cue is not None and cue not in self.colors:
            raise ValueError(f"unknown cue colour {cue!r}; valid colours for this env: {list(self.colors)}")
        rngs = self._batched_episode_rng[env_idx.cpu().numpy()].rngs
        return [((self.colors[rng.randint(len(self.colors))] if cue is None else cue),) for rng in rngs]

    def _instruction_for(self, program: tuple[str, ...]) -> str:
        return INSTRUCTION

    def cue_visible(self) -> torch.Tensor:
        """``[E]`` True during the cue phase (the first ``cue_steps`` env steps)."""
        return self.elapsed_steps.to(self.device) < self.cue_steps

    def ready_for_presses(self) -> torch.Tensor:
        return ~self.cue_visible()

    def _initialize_task_objects(self, env_idx: torch.Tensor, options: dict) -> None:
        self._place_cue_lights(visible=torch.ones(self.num_envs, dtype=torch.bool, device=self.device))

    def _place_cue_lights(self, visible: torch.Tensor) -> None:
        target = self._program[:, 0]  # [E]
        for i, light in enumerate(self.cue_lights):
            shown = visible & (target == i)  # [E]
            p = torch.tensor(CUE_POS, device=self.device).repeat(self.num_envs, 1)  # [E, 3]
            p[:, 2] = torch.where(shown, p[:, 2], torch.full_like(p[:, 2], HIDDEN_Z))
            light.set_pose(Pose.create_from_pq(p=p))

    def _after_control_step(self) -> None:
        super()._after_control_step()
        # elapsed_steps is incremented after the control step: the next observation is at elapsed + 1
        self._place_cue_lights(visible=(self.elapsed_steps.to(self.device) + 1) < self.cue_steps)

    def step(self, action: Any) -> Any:
        if action is not None:
            action = common.to_tensor(action, device=self.device)
            if action.ndim == 1:
                action = action[None]
            hold = torch.zeros_like(action)
            hold[:, -1] = CUE_HOLD_GRIPPER
            action = torch.where(self.cue_visible()[:, None], hold, action)  # [E, 4]
        return super().step(action)

    def _task_fields(self) -> dict[str, torch.Tensor]:
        fields = super()._task_fields()
        palette = list(PALETTE)
        idx = torch.tensor([palette.index(c) for c in self.colors], device=self.device)[self._program[:, 0]]
        cue = torch.nn.functional.one_hot(idx, len(palette)).float()  # [E, P]
        fields["cue"] = cue * self.cue_visible()[:, None].float()
        return fields

    def memoryless_ceiling(self, limit_steps: int | None = None) -> float:
        """Best success rate of a memoryless policy: 1/N guess x the stopping factor (``ceiling.py``);
        with a fixed ``cue`` nothing is hidden and only the stopping factor remains."""
        limit = remember_color_limit_steps(self.chunk_size) if limit_steps is None else limit_steps
        if self._fixed_cue is not None:
            return sequence_ceiling((self._fixed_cue,), limit // self.chunk_size)
        return cue_ceiling(self.num_buttons, limit // self.chunk_size)


register_task_hooks("RememberColor-v1", MEMORY_TASK_HOOKS)
