import itertools

import numpy as np
import pytest

from recast_rl.envs.tasks.button_base import episode_limit_steps
from recast_rl.envs.tasks.ceiling import (
    best_stop_probability,
    cue_ceiling,
    sequence_ceiling,
    stop_probability,
)


def brute_force_success(program, limit_calls, q):
    """Exact success probability of a memoryless policy ``q = {action: prob}`` ("idle" or a colour),
    enumerating every decision sequence: each decision takes one call; success = the presses equal the
    program and the decision right after the last press is an idle (the hold), within the limit."""
    total = 0.0
    for n_decisions in range(len(program) + 1, limit_calls + 1):
        for seq in itertools.product(list(q), repeat=n_decisions):
            presses = [a for a in seq if a != "idle"]
            if presses == list(program) and seq[-1] == "idle" and seq[-2] != "idle":
                total += float(np.prod([q[a] for a in seq]))
    return total


def test_dp_matches_enumeration():
    program, limit = ("orange", "blue"), 5
    q = {"idle": 0.3, "orange": 0.4, "blue": 0.3}
    r = {c: q[c] / (1 - q["idle"]) for c in ("orange", "blue")}
    dp = stop_probability(len(program), limit, np.array([q["idle"]]))[0] * r["orange"] * r["blue"]
    assert dp == pytest.approx(brute_force_success(program, limit, q), rel=1e-9)


def test_deterministic_maps_score_zero():
    # always idle never presses; always pressing never stops
    assert stop_probability(2, 10, np.array([0.0, 1.0])).tolist() == [0.0, 0.0]


def test_ceiling_ordering_and_limits():
    limit = episode_limit_steps(3) // 8
    t1 = sequence_ceiling(("orange", "blue", "blue"), limit)
    t3 = sequence_ceiling(("blue", "blue", "blue"), limit)
    assert 0 < t1 < t3 < 1
    assert t1 == pytest.approx((1 / 3) * (2 / 3) ** 2 * best_stop_probability(3, limit))
    assert best_stop_probability(1, 200) > best_stop_probability(1, 10)  # more time, better guessing


def test_cue_ceiling_is_a_guess():
    limit = 12
    assert cue_ceiling(3, limit) == pytest.approx(best_stop_probability(1, limit) / 3)
    assert cue_ceiling(3, limit) < 1 / 3
