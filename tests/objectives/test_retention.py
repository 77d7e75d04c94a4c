"""Retention past the training window (slow): trained on T = 4, the memory still recalls the cue 8 and 16 frames
after it.

The task is the hard recall task with a query marker (``recast_rl/benchmarks/recall_data.py``): frame 0 shows a ±1 cue,
later frames hide it, one more task-state channel marks the decision frame (as the button tasks' observation
marks when a press is due), and only the decision frame's chunk depends on the cue. Training draws the decision
frame per T = 4 window from 1 .. 3 (``varied_query_windows``); evaluation puts it 8 and 16 frames after the cue
(7 and 15 distractor writes). Where the plain task (``test_recall.py``) leaves what to answer past the window
undefined, here "when to answer" is in the input, so the gaps measure only whether the memory keeps the cue.

The memory: the ``fast`` flavour, writes from the policy's own K-step generation (``write_source="generated"``,
as at deployment), and in training every write applied 1 .. 4 times (``write_repeats=4``, drawn per position:
the reads of a T = 4 window meet states of up to 12 writes; evaluation writes once per frame). The training is
otherwise ``test_recall.py``'s (tiny, Adam 1e-3, warmup + cosine, clip 1, 1,500 steps, its seeding).
Decision-frame loss / cue-blind floor over six seeds (``scripts/recall_probe.py``, docs/results.md "Repeated
writes in training"; the test runs seeds 0-2):

    gap 8, seeds 0-5     write_repeats 4:           0.009/0.012/0.009/0.023/0.014/0.012   (6 of 6 <= 0.1)
                         once, token gate bias -2:  0.021/0.012/0.013/0.024/0.053/0.022   (6 of 6)
                         once:                      0.044/0.012/0.014/3.097/0.014/0.015   (5 of 6)
    gap 16, seeds 0-5    write_repeats 4:           0.008/0.015/0.010/0.019/0.013/0.009   (6 of 6)
                         once, token gate bias -2:  0.065/0.015/0.027/0.238/2.892/0.075   (4 of 6)
                         once:                      0.408/0.013/0.016/9.339/0.011/0.023   (4 of 6)

So both gaps are asserted on every seed. Matched Base, trained the same way, stays at the floor (so the test can
fail). Run with ``-o log_cli=true --log-cli-level=INFO`` to see the figures.
"""

import logging

import pytest

from recast_rl.benchmarks.recall import LEARN_STEPS, last_frame_ratio, one_thread, recall_policy, train_recall
from recast_rl.benchmarks.recall_data import query_windows, varied_query_windows
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)

GAPS = (8, 16)  # frames between the cue and the decision frame; training's longest is 3
WRITE_SOURCE = "generated"
WRITE_REPEATS = 4


def _trained(memory: str, seed: int) -> RecastPolicy:
    with one_thread():  # tiny ops: a second thread only adds contention on a shared machine
        policy = recall_policy(memory, seed, task_state_dim=2)  # the query marker's channel
        train_recall(policy, seed, LEARN_STEPS, windows_fn=varied_query_windows, write_source=WRITE_SOURCE,
                     write_repeats=WRITE_REPEATS)
    return policy


def _decision_ratio(policy: RecastPolicy, gap: int) -> float:
    """Decision-frame loss / floor on ``test_recall.py``'s 128 held-out windows, query-marked, decision ``gap``
    frames after the cue."""
    return last_frame_ratio(policy, gap, windows_fn=query_windows, write_source=WRITE_SOURCE)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recall_is_retained_8_and_16_frames_after_the_cue(seed, record_property):
    policy = _trained("shared", seed)
    ratios = {gap: _decision_ratio(policy, gap) for gap in GAPS}
    logger.info("seed %d, decision-frame loss / floor by gap: %s, %d guard trips", seed,
                {g: round(r, 4) for g, r in ratios.items()}, policy.memory.num_guard_resets)
    record_property(f"retention_seed{seed}", ratios)
    assert policy.memory.num_guard_resets == 0
    assert all(ratio <= 0.1 for ratio in ratios.values()), ratios


@pytest.mark.slow
def test_matched_base_cannot_retain_what_it_never_stores():
    """The control: the same training without memory stays at the floor at both gaps (measured 1.07 / 0.92: the
    128 windows' estimate of a loss at the floor; the bar is far from both that and the memory's 0.1)."""
    policy = _trained("none", 0)
    ratios = {gap: _decision_ratio(policy, gap) for gap in GAPS}
    logger.info("Matched Base, decision-frame loss / floor by gap: %s", {g: round(r, 4) for g, r in ratios.items()})
    assert all(ratio >= 0.5 for ratio in ratios.values()), ratios
