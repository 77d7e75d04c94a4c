"""Button programs: validation, named programs (T1-T3), instruction text, a training distribution.

A *program* is the instructed sequence of button presses, e.g. ``("orange", "blue", "blue")``.
Programs are written with colour names; the envs turn them into button indices with
:func:`program_to_indices`.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: RGBA colour of every button colour name the tasks know (linear 0-1 floats).
PALETTE: dict[str, tuple[float, float, float, float]] = {
    "orange": (1.0, 0.45, 0.0, 1.0),
    "blue": (0.05, 0.2, 0.9, 1.0),
    "green": (0.1, 0.75, 0.2, 1.0),
}

MIN_PROGRAM_LENGTH = 1
MAX_PROGRAM_LENGTH = 4

#: The paper's memory tasks (Table 6): T1, T2, T3.
NAMED_PROGRAMS: dict[str, tuple[str, ...]] = {
    "T1": ("orange", "blue", "blue"),
    "T2": ("blue", "orange", "orange"),
    "T3": ("blue", "blue", "blue"),
}

_COUNT_WORDS = {1: "once", 2: "twice", 3: "three times", 4: "four times"}


def validate_colors(colors: Sequence[str]) -> tuple[str, ...]:
    """Check a tuple of button colour names (distinct, known) and return it as a tuple."""
    colors = tuple(colors)
    if not colors:
        raise ValueError("colors must name at least one button colour, got an empty sequence")
    unknown = [c for c in colors if c not in PALETTE]
    if unknown:
        raise ValueError(f"unknown button colour(s) {unknown} in colors={colors}; valid: {sorted(PALETTE)}")
    if len(set(colors)) != len(colors):
        raise ValueError(f"colors must be distinct, got {colors}")
    return colors


def resolve_program(program: str | Sequence[str], colors: Sequence[str]) -> tuple[str, ...]:
    """A program given as a named program ("T1") or a colour sequence, checked against ``colors``.

    Raises ``ValueError`` naming the bad entry and the valid choices: only a name or a list/tuple of
    colour names is a program (a dict would silently become its keys, an int is no sequence).
    """
    expected = (f"a named program {sorted(NAMED_PROGRAMS)} or a list/tuple of colour names such as "
                f"{list(NAMED_PROGRAMS['T1'])}")
    if not isinstance(program, (str, list, tuple)):
        raise ValueError(f"sequence={program!r} is invalid: a {type(program).__name__}; expected {expected}")
    if not isinstance(program, str) and not all(isinstance(c, str) for c in program):
        raise ValueError(f"sequence={program!r} is invalid: entries of types "
                         f"{sorted({type(c).__name__ for c in program})}; expected {expected}")
    if isinstance(program, str):
        if program not in NAMED_PROGRAMS:
            raise ValueError(
                f"unknown named program {program!r}; valid names: {sorted(NAMED_PROGRAMS)} "
                f"(or pass a list of colours such as ['orange', 'blue'])"
            )
        program = NAMED_PROGRAMS[program]
    program = tuple(program)
    if not MIN_PROGRAM_LENGTH <= len(program) <= MAX_PROGRAM_LENGTH:
        raise ValueError(
            f"sequence length must be in [{MIN_PROGRAM_LENGTH}, {MAX_PROGRAM_LENGTH}], "
            f"got {len(program)} ({list(program)})"
        )
    for color in program:
        if color not in colors:
            raise ValueError(
                f"unknown colour {color!r} in sequence {list(program)}; valid colours for this env: {list(colors)}"
            )
    return program


def program_to_indices(program: Sequence[str], colors: Sequence[str]) -> list[int]:
    """Button indices of a (resolved) program: ``colors.index`` of each press."""
    return [list(colors).index(c) for c in program]


def instruction_text(program: Sequence[str]) -> str:
    """Instruction generated from a program: runs of one colour are counted.

    >>> instruction_text(("orange", "blue", "blue"))
    'press orange once, then blue twice'
    >>> instruction_text(("blue", "blue", "blue"))
    'press blue three times'
    """
    if not program:
        raise ValueError("cannot write an instruction for an empty program")
    runs: list[tuple[str, int]] = []
    for color in program:
        if runs and runs[-1][0] == color:
            runs[-1] = (color, runs[-1][1] + 1)
        else:
            runs.append((color, 1))
    parts = [f"{color} {_COUNT_WORDS[count]}" for color, count in runs]
    return "press " + ", then ".join(parts)


@functools.cache
def _programs_by_text() -> dict[str, tuple[str, ...]]:
    """:func:`instruction_text` inverted over every program of 1-4 presses over :data:`PALETTE`."""
    lengths = range(MIN_PROGRAM_LENGTH, MAX_PROGRAM_LENGTH + 1)
    return {instruction_text(p): p for n in lengths for p in itertools.product(PALETTE, repeat=n)}


def program_from_instruction(text: str) -> tuple[str, ...] | None:
    """The program an instruction written by :func:`instruction_text` names; ``None`` for any other text
    (another task's instruction, e.g. PushCube's).

    >>> program_from_instruction("press orange once, then blue twice")
    ('orange', 'blue', 'blue')
    >>> program_from_instruction("push the cube to the goal") is None
    True
    """
    return _programs_by_text().get(text)


#: classes of "the next press": each colour of :data:`PALETTE`, in its order, then "the program is done"
NEXT_PRESS_CLASSES: tuple[str, ...] = (*PALETTE, "done")
#: the label of a frame whose instruction names no program (cross-entropy's ignore index)
NO_NEXT_PRESS = -100


def next_press_table(instructions: Sequence[str]) -> np.ndarray:
    """``[I, MAX_PROGRAM_LENGTH + 1]`` int64: row i, column k is the class (:data:`NEXT_PRESS_CLASSES`) of
    instruction i's press k, "done" from its program's end on; :data:`NO_NEXT_PRESS` for a text that names no
    program. Indexed by (instruction id, correct presses so far) it labels every frame with its next press."""
    done = NEXT_PRESS_CLASSES.index("done")
    table = np.full((len(instructions), MAX_PROGRAM_LENGTH + 1), NO_NEXT_PRESS, dtype=np.int64)
    colours = list(PALETTE)
    for row, text in enumerate(instructions):
        program = program_from_instruction(text)
        if program is not None:
            table[row] = [colours.index(program[k]) if k < len(program) else done
                          for k in range(MAX_PROGRAM_LENGTH + 1)]
    return table


@dataclass(frozen=True)
class ProgramDistribution:
    """Training distribution of programs: length uniform in ``lengths``, each press uniform over colours.

    Attributes:
        lengths: allowed program lengths, each in [1, 4].
        exclude: programs never sampled (e.g. held-out evaluation programs such as T1-T3), as names or
            colour tuples.
    """

    lengths: tuple[int, ...] = (1, 2, 3, 4)
    exclude: tuple[str | tuple[str, ...], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "lengths", tuple(int(n) for n in self.lengths))
        object.__setattr__(self, "exclude", tuple(p if isinstance(p, str) else tuple(p) for p in self.exclude))
        bad = [n for n in self.lengths if not MIN_PROGRAM_LENGTH <= n <= MAX_PROGRAM_LENGTH]
        if not self.lengths or bad:
            raise ValueError(
                f"lengths must be a non-empty subset of [{MIN_PROGRAM_LENGTH}, {MAX_PROGRAM_LENGTH}], "
                f"got {self.lengths}"
            )

    def sample(self, rng: np.random.RandomState, colors: Sequence[str]) -> tuple[str, ...]:
        """One program; resamples until it is not excluded (raises if every program is excluded)."""
        excluded = {resolve_program(p, colors) for p in self.exclude}
        total = sum(len(colors) ** n for n in self.lengths)
        if len(excluded) >= total:
            raise ValueError(f"exclude={self.exclude} removes every program of lengths {self.lengths}")
        while True:
            length = int(rng.choice(self.lengths))
            program = tuple(colors[int(i)] for i in rng.randint(0, len(colors), size=length))
            if program not in excluded:
                return program
