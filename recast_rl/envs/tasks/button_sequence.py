"""ButtonSequence-v1: press coloured buttons in an instructed order (paper tasks T1-T2)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
from recast_rl.envs.tasks.programs import (
    MAX_PROGRAM_LENGTH,
    ProgramDistribution,
    instruction_text,
    resolve_program,
)


@register_env("ButtonSequence-v1", max_episode_steps=episode_limit_steps(MAX_PROGRAM_LENGTH))
class ButtonSequenceEnv(ButtonTaskEnv):
    """
    **Task Description:**
    Two or three coloured momentary buttons sit in a row on the table in front of the Panda arm
    (within about 10 cm of the home pose). The instruction names a program, a sequence of 1-4
    presses over the buttons (e.g. "press orange once, then blue twice"). The robot must press
    exactly that sequence and then stop. Nothing in the observation shows how many presses were
    made, so the policy has to remember its progress.

    **Randomizations:**
    - the buttons' order along the row is a random permutation; each button gets +-1 cm xy jitter
    - the robot's rest joint positions get N(0, 0.02) noise (ManiSkill's table scene)
    - the program, when not given, is drawn from ``program_distribution`` (length uniform in 1-4,
      each press uniform over the buttons)

    **Success Conditions:**
    - the registered presses equal the program, and no further press happens for
      ``HOLD_CALLS * chunk_size`` env steps after the last one (2 policy calls)
    - a wrong or extra press ends the episode as a failure (``fail``; terminated)

    Args:
        sequence: the program, as colour names or a named program ("T1", "T2", "T3"); ``None``
            samples one per episode from ``program_distribution``. ``reset(options={"sequence": ...})``
            overrides it for that reset only.
        program_distribution: training distribution used when no sequence is given (or its fields as a
            mapping, e.g. ``{"lengths": [1, 2, 3, 4], "exclude": ["T1", "T2", "T3"]}``).
        colors: the buttons (default orange, blue).
        chunk_size: the policy's chunk length H (the hold is 2 H steps).
    """

    def __init__(
        self,
        *args: Any,
        sequence: str | Sequence[str] | None = None,
        program_distribution: ProgramDistribution | Mapping[str, Any] | None = None,
        colors: Sequence[str] = DEFAULT_COLORS,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        **kwargs: Any,
    ) -> None:
        self._fixed_program = None if sequence is None else resolve_program(sequence, tuple(colors))
        if isinstance(program_distribution, Mapping):  # from a YAML config
            program_distribution = ProgramDistribution(**program_distribution)
        self.program_distribution = program_distribution or ProgramDistribution()
        super().__init__(*args, colors=colors, chunk_size=chunk_size, **kwargs)

    def reset(self, seed: Any = None, options: dict | None = None) -> Any:
        """ManiSkill's reset; ``options["sequence"]`` (a named program or a list/tuple of colour names) is
        checked first, so a bad one is a ValueError before anything is reset."""
        if isinstance(options, Mapping) and "sequence" in options:
            resolve_program(options["sequence"], self.colors)
        return super().reset(seed=seed, options=options)

    def _choose_programs(self, env_idx: torch.Tensor, options: dict) -> list[tuple[str, ...]]:
        if "sequence" in options:
            return [resolve_program(options["sequence"], self.colors)] * len(env_idx)
        if self._fixed_program is not None:
            return [self._fixed_program] * len(env_idx)
        rngs = self._batched_episode_rng[env_idx.cpu().numpy()].rngs
        return [self.program_distribution.sample(rng, self.colors) for rng in rngs]

    def _instruction_for(self, program: tuple[str, ...]) -> str:
        return instruction_text(program)

    def memoryless_ceiling(self, program: str | Sequence[str] | None = None, limit_steps: int | None = None) -> float:
        """Best success rate of a memoryless policy (derivation: ``ceiling.py``, ``docs/tasks.md``).

        Args:
            program: the program (default: this env's fixed sequence).
            limit_steps: episode limit in env steps (default: ``episode_limit_steps(len(program), H)``).
        """
        program = self._fixed_program if program is None else resolve_program(program, self.colors)
        if program is None:
            raise ValueError("this env samples its programs: pass program=... to memoryless_ceiling")
        limit = episode_limit_steps(len(program), self.chunk_size) if limit_steps is None else limit_steps
        return sequence_ceiling(program, limit // self.chunk_size)


register_task_hooks("ButtonSequence-v1", MEMORY_TASK_HOOKS)
