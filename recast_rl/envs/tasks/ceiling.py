"""Memoryless ceilings: the best success rate of a policy that sees only the current observation.

Model (documented in ``docs/tasks.md``). In every memory task the observation at a *decision
frame* (the arm back in the home region, about to choose its next press) has the same
distribution whatever the progress: the whitelist hides presses, timers and cues, and the home
pose is jittered independently of progress. A memoryless policy therefore chooses its next move
from one fixed distribution at every decision: press button ``c`` with probability ``q_c`` or
idle for one policy call with probability ``q_0`` (idling is how it can stop). Stochastic maps
include every deterministic one (a deterministic map always presses the same button or always
idles and scores 0 whenever a program needs a stop, i.e. always).

For a program ``s_1..s_n`` the press identities are independent of the idle/press timing, so

    P(success) = prod_i r_{s_i} * f(q_0),   r_c = q_c / (1 - q_0),

where ``f(q_0)`` is the probability that the n-th press happens and is followed by
``hold_idles`` idle decisions within the episode limit. ``prod_i r_{s_i}`` is maximised by the
empirical colour frequencies (``r_c = m_c / n``, ``m_c`` = presses of colour c), and
``f`` is maximised by exhaustive search over a fine grid of ``q_0`` (dynamic programming over
calls used). Timing is optimistic (a press costs ``press_calls`` = 1 call, one idle call
satisfies the hold), so the value is an upper bound on what any memoryless policy that keeps to
the home-return protocol can reach.

What no whitelist can exclude: a policy could store information in its own pose (e.g. hover
left after an orange press). The ceiling is for policies that return to the home region
between presses, as the expert demonstrations do.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Sequence

import numpy as np

#: optimistic duration of one press cycle for the ceiling, in policy calls
CEILING_PRESS_CALLS = 1
#: idle decisions needed after the last press for the hold (optimistic: the hold starts mid-cycle)
CEILING_HOLD_IDLES = 1
#: grid resolution of the exhaustive search over the idle probability q_0
CEILING_GRID_POINTS = 2001


def stop_probability(
    num_presses: int,
    limit_calls: int,
    q_idle: np.ndarray,
    press_calls: int = CEILING_PRESS_CALLS,
    hold_idles: int = CEILING_HOLD_IDLES,
) -> np.ndarray:
    """f(q_0): P(exactly ``num_presses`` presses, then ``hold_idles`` idles, all within ``limit_calls``).

    Args:
        num_presses: program length n >= 1.
        limit_calls: episode limit in policy calls.
        q_idle: idle probabilities ``[G]`` (a grid).
    Returns:
        ``[G]`` success probability of the timing part, for each q_0.
    """
    if num_presses < 1 or limit_calls < 1:
        raise ValueError(f"num_presses and limit_calls must be >= 1, got {num_presses}, {limit_calls}")
    q_idle = np.asarray(q_idle, dtype=np.float64)
    q_press = 1.0 - q_idle
    # mass[k, t, g]: probability of standing at a decision with k presses done after t calls
    mass = np.zeros((num_presses + 1, limit_calls + 1, q_idle.shape[0]))
    mass[0, 0] = 1.0
    for t in range(limit_calls + 1):
        for k in range(num_presses):
            m = mass[k, t]
            if t + 1 <= limit_calls:
                mass[k, t + 1] += m * q_idle
            if t + press_calls <= limit_calls:
                mass[k + 1, t + press_calls] += m * q_press
    ok_t = np.arange(limit_calls + 1) + hold_idles <= limit_calls  # [T+1]
    return (mass[num_presses] * ok_t[:, None]).sum(0) * q_idle**hold_idles  # [G]


@functools.lru_cache(maxsize=256)
def best_stop_probability(num_presses: int, limit_calls: int) -> float:
    """max over q_0 of :func:`stop_probability` (exhaustive grid search; cached per argument pair)."""
    grid = np.linspace(0.0, 1.0, CEILING_GRID_POINTS)
    return float(stop_probability(num_presses, limit_calls, grid).max())


def sequence_ceiling(program: Sequence[str], limit_calls: int) -> float:
    """Memoryless ceiling of a press program (ButtonSequence, ButtonCount)."""
    n = len(program)
    identity = float(np.prod([(m / n) ** m for m in Counter(program).values()]))
    return identity * best_stop_probability(n, limit_calls)


def cue_ceiling(num_choices: int, limit_calls: int) -> float:
    """Memoryless ceiling of a one-press task whose target is a hidden uniform cue among ``num_choices``.

    After the cue is hidden nothing in the observation depends on it, so any press distribution hits the
    target with probability sum_c r_c / num_choices = 1 / num_choices.
    """
    if num_choices < 1:
        raise ValueError(f"num_choices must be >= 1, got {num_choices}")
    return best_stop_probability(1, limit_calls) / num_choices
