"""ButtonCount-v1: press one button k times (paper task T3 is blue, k = 3)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from mani_skill.utils.registration import register_env

from recast_rl.envs.hooks import register_task_hooks
from recast_rl.envs.tasks.button_base import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_COLORS,
    MEMORY_TASK_HOOKS,
    ButtonTaskEnv,
    episode_limit_steps,
)
from recast_rl.envs.tasks.ceiling import sequence_ceiling
from recast_rl.envs.tasks.programs import MAX_PROGRAM_LENGTH, MIN_PROGRAM_LENGTH, instruction_text

DEFAULT_COUNTS = (1, 2, 3, 4)  # the training distribution of k unless ``counts=`` says otherwise


@register_env("ButtonCount-v1", max_episode_steps=episode_limit_steps(MAX_PROGRAM_LENGTH))
class ButtonCountEnv(ButtonTaskEnv):
    """
    **Task Description:**
    Two or three coloured momentary buttons sit in a row in front of the Panda arm. The instruction
    asks for one button to be pressed k times (k in 1-4, e.g. "press blue three times"), then the
    robot must stop. Nothing in the observation shows how many presses were made.

    **Randomizations:**
    - the buttons' order along the row is a random permutation; each button gets +-1 cm xy jitter
    - the robot's rest joint positions get N(0, 0.02) noise (ManiSkill's table scene)
    - the target colour and count, when not given, are drawn uniformly (colour over the buttons,
      k over ``counts``)

    **Success Conditions:**
    - exactly k presses of the target button, then no press for ``HOLD_CALLS * chunk_size`` env
      steps (2 policy calls)
    - a press of another button or a (k+1)-th press ends the episode as a failure (``fail``)

    Args:
        color: the button to press (``None``: sampled per episode).
        count: k (``None``: sampled per episode from ``counts``).
        counts: the training distribution of k.
        colors: the buttons; chunk_size: the policy's H.
        ``reset(options={"color": ..., "count": ...})`` overrides either for that reset.
    """

    def __init__(
        self,
        *args: Any,
        color: str | None = None,
        count: int | None = None,
        counts: Sequence[int] = DEFAULT_COUNTS,
        colors: Sequence[str] = DEFAULT_COLORS,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        **kwargs: Any,
    ) -> None:
        self.counts = tuple(int(k) for k in counts)
        for k in (*self.counts, *(() if count is None else (count,))):
            self._check_count(k)
        if not self.counts:
            raise ValueError("counts must not be empty")
        self._fixed_color = color
        self._fixed_count = count
        super().__init__(*args, colors=colors, chunk_size=chunk_size, **kwargs)
        if color is not None:
            self._check_color(color)

    @staticmethod
    def _check_count(k: int) -> None:
        if not MIN_PROGRAM_LENGTH <= k <= MAX_PROGRAM_LENGTH:
            raise ValueError(f"count must be in [{MIN_PROGRAM_LENGTH}, {MAX_PROGRAM_LENGTH}], got {k}")

    def _check_color(self, color: str) -> None:
        if color not in self.colors:
            raise ValueError(f"unknown colour {color!r}; valid colours for this env: {list(self.colors)}")

    def _choose_programs(self, env_idx: torch.Tensor, options: dict) -> list[tuple[str, ...]]:
        rngs = self._batched_episode_rng[env_idx.cpu().numpy()].rngs
        programs = []
        for rng in rngs:
            color = options.get("color", self._fixed_color)
            count = options.get("count", self._fixed_count)
            color = self.colors[rng.randint(len(self.colors))] if color is None else color
            count = int(rng.choice(self.counts)) if count is None else int(count)
            self._check_color(color)
            self._check_count(count)
            programs.append((color,) * count)
        return programs

    def _instruction_for(self, program: tuple[str, ...]) -> str:
        return instruction_text(program)

    def memoryless_ceiling(self, count: int | None = None, limit_steps: int | None = None) -> float:
        """Best success rate of a memoryless policy for k = ``count`` (default: the fixed count).

        Derivation: ``ceiling.py`` / ``docs/tasks.md`` (the colour is in the instruction, so only the
        stopping problem remains).
        """
        count = self._fixed_count if count is None else count
        if count is None:
            raise ValueError("this env samples its count: pass count=... to memoryless_ceiling")
        self._check_count(count)
        limit = episode_limit_steps(count, self.chunk_size) if limit_steps is None else limit_steps
        return sequence_ceiling(("x",) * count, limit // self.chunk_size)


register_task_hooks("ButtonCount-v1", MEMORY_TASK_HOOKS)
