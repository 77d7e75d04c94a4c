import numpy as np
import pytest

from recast_rl.envs.tasks.programs import (
    NAMED_PROGRAMS,
    ProgramDistribution,
    instruction_text,
    resolve_program,
    validate_colors,
)

COLORS = ("orange", "blue")


def test_instruction_text_counts_runs():
    assert instruction_text(NAMED_PROGRAMS["T1"]) == "press orange once, then blue twice"
    assert instruction_text(NAMED_PROGRAMS["T2"]) == "press blue once, then orange twice"
    assert instruction_text(NAMED_PROGRAMS["T3"]) == "press blue three times"
    assert instruction_text(("blue", "orange", "blue", "blue")) == "press blue once, then orange once, then blue twice"
    assert instruction_text(("orange",) * 4) == "press orange four times"


def test_resolve_program_named_and_explicit():
    assert resolve_program("T1", COLORS) == ("orange", "blue", "blue")
    assert resolve_program(["blue"], COLORS) == ("blue",)


def test_unknown_colour_lists_valid_colours():
    with pytest.raises(ValueError, match=r"'red'.*\['orange', 'blue'\]"):
        resolve_program(["orange", "red"], COLORS)


@pytest.mark.parametrize("program", [[], ["blue"] * 5])
def test_program_length_checked(program):
    with pytest.raises(ValueError, match="length must be in"):
        resolve_program(program, COLORS)


def test_unknown_named_program():
    with pytest.raises(ValueError, match=r"T9.*T1"):
        resolve_program("T9", COLORS)


def test_colors_validated():
    with pytest.raises(ValueError, match=r"purple.*valid"):
        validate_colors(["orange", "purple"])
    with pytest.raises(ValueError, match="distinct"):
        validate_colors(["blue", "blue"])


def test_distribution_respects_lengths_and_exclusions():
    dist = ProgramDistribution(lengths=(3,), exclude=("T1", "T2", "T3"))
    rng = np.random.RandomState(0)
    programs = {dist.sample(rng, COLORS) for _ in range(300)}
    assert all(len(p) == 3 for p in programs)
    assert not programs & {NAMED_PROGRAMS[k] for k in ("T1", "T2", "T3")}
    assert len(programs) == 2**3 - 3  # every other length-3 program shows up


def test_distribution_checks_lengths():
    with pytest.raises(ValueError, match="lengths"):
        ProgramDistribution(lengths=(0, 5))


def test_an_instruction_gives_back_its_program_and_labels_every_press_then_done():
    import itertools

    from recast_rl.envs.tasks.programs import (
        NEXT_PRESS_CLASSES,
        NO_NEXT_PRESS,
        next_press_table,
        program_from_instruction,
    )

    for length in range(1, 5):
        for program in itertools.product(("orange", "blue", "green"), repeat=length):
            assert program_from_instruction(instruction_text(program)) == program
    for text in ("push the cube to the goal", "press red once", "press orange five times", "press orange once, then"):
        assert program_from_instruction(text) is None
    table = next_press_table(["press blue once, then orange twice", "push the cube"])
    done = NEXT_PRESS_CLASSES.index("done")
    assert table.tolist() == [[1, 0, 0, done, done], [NO_NEXT_PRESS] * 5]
