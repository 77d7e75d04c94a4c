"""Memory schedules of the training recipe: a window-length curriculum and an inner-lr warmup.

``WindowSchedule`` gives the window length T at each optimiser step from ``[[first_step, T], ...]``
(e.g. ``[[0, 2], [300, 4], [600, 8]]``: short unrolls first, so the meta-gradient through one write
is learned before it has to survive several). ``InnerLrWarmup`` ramps the memory's step size η from
``start``·η to η over ``steps`` optimiser steps (TTT-MLP's inner-lr warmup), through
``memory.step_scale``; deployment and validation always use the full η.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from recast_rl.core.validation import is_positive_int, require


@dataclass(frozen=True)
class WindowSchedule:
    """T per step: ``stages`` [(first_step, T), ...], first_step strictly increasing from 0."""

    stages: tuple[tuple[int, int], ...]

    @classmethod
    def parse(cls, value: Sequence[Sequence[Any]] | None, final_window: int) -> WindowSchedule:
        """From the config's ``window_schedule`` (None: T = ``final_window`` throughout)."""
        if value is None:
            return cls(((0, final_window),))
        expected = (f"a list of [first_step, T] pairs, first_step increasing from 0, T ints in "
                    f"[1, recipe.window={final_window}], e.g. [[0, 2], [300, 4]]")
        require(isinstance(value, Sequence) and len(value) > 0, "window_schedule", value, expected)
        stages = []
        for stage in value:
            require(isinstance(stage, Sequence) and len(stage) == 2
                    and isinstance(stage[0], int) and not isinstance(stage[0], bool) and stage[0] >= 0
                    and is_positive_int(stage[1]) and stage[1] <= final_window,
                    "window_schedule", value, expected)
            stages.append((int(stage[0]), int(stage[1])))
        starts = [s for s, _ in stages]
        require(starts[0] == 0 and all(a < b for a, b in itertools.pairwise(starts)), "window_schedule", value,
                expected)
        return cls(tuple(stages))

    def window_at(self, step: int) -> int:
        """T of optimiser step ``step`` (1-based, as the training loop counts)."""
        window = self.stages[0][1]
        for first, t in self.stages:
            if step > first:
                window = t
        return window

    @property
    def windows(self) -> tuple[int, ...]:
        return tuple(sorted({t for _, t in self.stages}))


@dataclass(frozen=True)
class InnerLrWarmup:
    """η multiplier ramping linearly from ``start`` to 1 over ``steps`` steps (``steps=0``: always 1)."""

    steps: int = 0
    start: float = 0.1

    def __post_init__(self) -> None:
        require(isinstance(self.steps, int) and not isinstance(self.steps, bool) and self.steps >= 0,
                "memory_schedule.inner_lr_warmup_steps", self.steps, "an int >= 0")
        require(isinstance(self.start, int | float) and 0 < self.start <= 1,
                "memory_schedule.inner_lr_warmup_start", self.start, "a float in (0, 1]")

    def scale_at(self, step: int) -> float:
        if self.steps == 0 or step >= self.steps:
            return 1.0
        return self.start + (1.0 - self.start) * step / self.steps
