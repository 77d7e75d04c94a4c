"""ButtonCount-v1: k presses of one button, then stop."""

import pytest

from recast_rl.envs.tasks.button_base import episode_limit_steps
from recast_rl.envs.tasks.ceiling import sequence_ceiling

ENV = "ButtonCount-v1"


def test_program_and_instruction(make_driver):
    d = make_driver(ENV, color="blue", count=3)
    b = d.base.colors.index("blue")
    assert d.base.get_instructions() == ["press blue three times"]
    assert d.base.program[0].tolist() == [b, b, b, -1]
    d.env.reset(seed=1, options={"color": "orange", "count": 1})
    assert d.base.get_instructions() == ["press orange once"]


def test_k_presses_then_hold_succeeds_and_one_more_fails(make_driver):
    d = make_driver(ENV, color="orange", count=2, chunk_size=4)
    b = d.base.colors.index("orange")
    d.press(b)
    d.press(b)
    assert d.base.progress.item() == 2 and not d.info["fail"].item()
    d.idle(d.base.hold_steps)
    assert d.info["success"].item() and d.terminated
    d.env.reset(seed=2)
    for _ in range(3):
        d.press(b)
    assert d.info["fail"].item() and d.terminated and not d.info["success"].item()
    # the (k+1)-th press is an extra press; the correct presses stay counted
    assert d.info["extra_press"].item() and not d.info["wrong_press"].item()
    assert d.info["progress"].item() == 2


def test_other_button_fails(make_driver):
    d = make_driver(ENV, color="orange", count=2)
    d.press(d.base.colors.index("blue"))
    assert d.info["fail"].item() and d.terminated
    assert d.info["wrong_press"].item() and not d.info["extra_press"].item()


def test_sampled_counts(make_driver):
    d = make_driver(ENV, counts=(2, 4))
    seen = set()
    for seed in range(10):
        d.env.reset(seed=seed)
        seen.add(d.base.program_length.item())
    assert seen == {2, 4}


def test_bad_arguments_name_the_value():
    import gymnasium as gym

    with pytest.raises(ValueError, match="count must be in"):
        gym.make(ENV, count=5, obs_mode="state")
    with pytest.raises(ValueError, match=r"'red'.*\['orange', 'blue'\]"):
        gym.make(ENV, color="red", obs_mode="state")


def test_ceiling(make_driver):
    d = make_driver(ENV, color="blue", count=3)
    limit = episode_limit_steps(3) // 8
    assert d.base.memoryless_ceiling() == pytest.approx(sequence_ceiling(("blue",) * 3, limit))
