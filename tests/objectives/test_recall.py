"""Learning to remember through the objective (slow): the hard recall task, its stability and retention.

The task of ``recast_rl.benchmarks.recall`` (``recall_data.cue_windows(every_frame=False)``): frame 0's
task state shows a ±1 cue, later frames show 0 and the same instruction, and only the **last**
frame's chunk depends on the cue (it is the cue everywhere; earlier chunks are 0). A policy without
memory sees the same input at every later frame, so it cannot beat the cue-blind floor
(``cue_blind_floor``: the Bayes-optimal flow-matching loss of a predictor that knows the target is
±c with equal odds but not which); Matched Base is trained alongside and must stay above it.

The memory under test is the CPU flavour the main job uses (``MEMORY_FLAVOURS["fast"]``) at the
``tiny`` widths (the ``small`` figures are in docs/results.md, ``scripts/memory_sweep.py``): three
seeds, T = 4, each must reach <= 10 % of the floor within 1,500 Adam steps; seed 0 trains on to 3,000
steps (at the schedule's final lr) and must stay there without a single guard trip
(``on_divergence="reset"`` counts trips instead of raising).
Optimiser: Adam 1e-3, grad-norm clip 1, train.py's warmup + cosine decay to 0.1 x lr over the
1,500 steps (with a constant lr the loss oscillates and 2 of 3 seeds were above 10 % at step
1,500: docs/results.md).

Retention past the window (the cue 4, 8 and 16 frames before the decision frame) is measured on the
same three seeds after 1,500 steps and is **not** learned reliably: the target (<= 10 % of
the floor at every gap, on every seed) is a strict xfail at gaps 4, 8 and 16, since each fails on
some seed under both numerics measured (seed 2 is above the floor itself at every gap under
both). Last-frame loss / floor, seeds 0 / 1 / 2 after 1,500 steps
(``scripts/recall_retention.py``, docs/results.md "Retention past the training window, per seed"):

    gap                    3 (in window)         4                   8                   16
    fast path              0.017/0.021/0.012     0.213/0.244/2.715   0.695/0.066/2.166   0.249/0.152/2.866
    main (f148d1f)         0.025/0.016/0.010     0.490/0.732/4.496   0.488/0.084/2.902   0.326/0.192/3.966

Why (``scripts/recall_probe.py``, docs/results.md "Why retention past the window fails"): no input marks the
decision frame, so the memory must count frames, and every seed writes at distractor frames 0.4-1.6x what it
writes at the cue; the cue stays linearly decodable from W_t at every gap (98-100 %), but the read past the
window meets states it never saw. With a decision-frame marker in the task state, the seeds whose distractor
writes are small (~0.1 of the cue's) retain to gap 8 (2 of 3) and 16 (1 of 3); the third does not. With the
marker, decision frames drawn per window and every training write applied 1 .. 4 times
(``write_repeats``), gaps 8 and 16 hold on every seed of six and are asserted (seeds 0-2) in
``test_retention.py``.

A bar that passes under one numerics and fails under the other is not a bar: seed 0 after 3,000
steps (what the retention tests asserted on before) measured 0.054 / 0.081 / 0.345 at gaps 4 / 8 / 16
on main and 0.041 / 0.166 / 0.082 with the fast path's fused projections (same math, float32 rounding
only), so "<= 10 % at gap 8" passed on one and "<= 10 % at gap 16" on the other. Its retention is
logged, not asserted.

The figures are logged; run with ``-o log_cli=true --log-cli-level=INFO`` to see them.
"""

import logging
from collections.abc import Iterator
from typing import NamedTuple

import pytest

from recast_rl.benchmarks.recall import (
    LEARN_STEPS,
    STABLE_STEPS,
    Optimiser,
    last_frame_ratio,
    one_thread,
    recall_policy,
    retention,
    train_recall,
)
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)
# one pytest-xdist worker runs the whole module, so the three seeds' trainings (the module fixture) run once
pytestmark = pytest.mark.xdist_group("recall_trainings")

SEEDS = (0, 1, 2)


class Run(NamedTuple):
    """One seed: the policy, its last-frame ratio and its ratio at each of RETENTION_GAPS after LEARN_STEPS."""

    policy: RecastPolicy
    ratio: float
    retention: dict[int, float]
    optimizer: Optimiser


@pytest.fixture(scope="module")
def trained() -> Iterator[dict[int, Run]]:
    """{seed: Run} after LEARN_STEPS; seed 0's policy then continues to STABLE_STEPS."""
    with one_thread():  # tiny ops: a second thread only adds contention on a shared machine
        runs = {}
        for seed in SEEDS:
            policy = recall_policy("shared", seed)
            optimizer = train_recall(policy, seed, LEARN_STEPS)
            runs[seed] = Run(policy, last_frame_ratio(policy), retention(policy), optimizer)
        logger.info("last-frame loss / floor after %d steps: %s", LEARN_STEPS,
                    {s: round(r.ratio, 4) for s, r in runs.items()})
        logger.info("retention (last-frame loss / floor by gap) after %d steps: %s", LEARN_STEPS,
                    {s: {g: round(v, 4) for g, v in r.retention.items()} for s, r in runs.items()})
        train_recall(runs[0].policy, 0, STABLE_STEPS - LEARN_STEPS, start=LEARN_STEPS, optimizer=runs[0].optimizer)
        yield runs


@pytest.mark.slow
def test_memory_learns_the_last_frame_only_recall_on_every_seed(trained, record_property):
    ratios = {seed: run.ratio for seed, run in trained.items()}
    record_property("last_frame_over_floor", ratios)
    assert all(ratio <= 0.1 for ratio in ratios.values()), ratios


@pytest.mark.slow
def test_memory_stays_learned_without_a_guard_trip(trained, record_property):
    """Seed 0 after STABLE_STEPS; its retention is logged, not asserted (one seed's rounding: module docstring)."""
    policy = trained[0].policy
    ratio = last_frame_ratio(policy)
    retained = retention(policy)
    logger.info("seed 0 after %d steps: %.4f of the floor, %d guard trips, retention %s", STABLE_STEPS, ratio,
                policy.memory.num_guard_resets, {g: round(v, 4) for g, v in retained.items()})
    record_property("retention_seed0_stable", retained)
    assert policy.memory.num_guard_resets == 0
    assert ratio <= 0.1


def _not_retained(gap: int) -> pytest.MarkDecorator:
    """Strict, and only for the assertion: a fixture or model error still fails."""
    reason = (f"gap {gap}: not <= 10 % of the floor on every seed after {LEARN_STEPS} steps, on the fast path nor "
              "on main's numerics before it (per-seed figures: module docstring, docs/results.md)")
    return pytest.mark.xfail(strict=True, raises=AssertionError, reason=reason)


@pytest.mark.slow
@pytest.mark.parametrize("gap", [
    pytest.param(4, marks=_not_retained(4)),
    pytest.param(8, marks=_not_retained(8)),
    pytest.param(16, marks=_not_retained(16)),
])
def test_recall_is_retained_beyond_the_training_window(trained, gap, record_property):
    """The target: trained on T = 4, every seed recalls the cue ``gap`` frames later (<= 10 % of the floor).

    Not met at any gap on every seed, on this branch (fast path) nor on main's numerics before it: strict
    xfails, each failing on at least one seed under both (per-seed figures: the module docstring).
    """
    ratios = {seed: run.retention[gap] for seed, run in trained.items()}
    record_property(f"retention_gap{gap}", ratios)
    assert all(ratio <= 0.1 for ratio in ratios.values()), ratios


@pytest.mark.slow
def test_matched_base_stays_at_the_cue_blind_floor():
    """The control: the same training without memory cannot recall the cue (so the tests above can fail)."""
    with one_thread():
        policy = recall_policy("none", 0)
        train_recall(policy, 0, LEARN_STEPS)
        ratio = last_frame_ratio(policy)
    logger.info("Matched Base after %d steps: %.4f of the floor", LEARN_STEPS, ratio)
    assert ratio >= 1.0
