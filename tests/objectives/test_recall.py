"""Learning to remember through the objective (slow): the hard recall task, its stability and retention.

Synthetic windows (``tests/objectives/synthetic.py``, ``cue_windows(every_frame=False)``): frame 0's
task state shows a ±1 cue, later frames show 0 and the same instruction, and only the **last**
frame's chunk depends on the cue (it is the cue everywhere; earlier chunks are 0). A policy without
memory sees the same input at every later frame, so it cannot beat the cue-blind floor
(``cue_blind_floor``: the Bayes-optimal flow-matching loss of a predictor that knows the target is
±c with equal odds but not which); Matched Base is trained alongside and must stay above it.

The memory under test is the CPU flavour the main job uses (``MEMORY_FLAVOURS["fast"]``) at the
``tiny`` widths (the ``small`` figures are in docs/results.md, ``scripts/memory_sweep.py``): three
seeds, T = 4, each must reach <= 10 % of the floor within 1,500 Adam steps; seed 0 trains on to 3,000
steps (at the schedule's final lr) and must stay there without a single guard trip
(``on_divergence="reset"`` counts trips instead of raising), then recall the cue 8 frames later
(16 frames later it does not yet: a strict xfail).
Optimiser: Adam 1e-3, grad-norm clip 1, train.py's warmup + cosine decay to 0.1 x lr over the
1,500 steps (with a constant lr the loss oscillates and 2 of 3 seeds were above 10 % at step
1,500: docs/results.md).

The figures are logged; run with ``-o log_cli=true --log-cli-level=INFO`` to see them.
"""

import logging

import pytest
import torch

from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.policy import RecastPolicy
from recast_rl.train.optim import make_scheduler
from tests.objectives.synthetic import ACTION_DIM, TASK_STATE_DIM, cue_blind_floor, cue_windows

logger = logging.getLogger(__name__)

FLAVOUR = "fast"
H, WINDOW, BATCH, REPLICAS, LR, GRAD_CLIP = 4, 4, 16, 2, 1e-3, 1.0  # as scripts/memory_sweep.py --schedule cosine
LEARN_STEPS, STABLE_STEPS = 1_500, 3_000
SEEDS = (0, 1, 2)
FLOOR = cue_blind_floor(H * ACTION_DIM)


def _policy(memory: str, seed: int) -> RecastPolicy:
    torch.manual_seed(seed)
    return RecastPolicy.from_preset("tiny", memory, action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                    memory_flavour=FLAVOUR, on_divergence="reset")


def _train(policy: RecastPolicy, seed: int, steps: int, start: int = 0, optimizer=None):
    """Adam with train.py's schedule: 50 warmup steps, cosine to 0.1 x LR at LEARN_STEPS, then 0.1 x LR."""
    data = torch.Generator().manual_seed(seed * 7919 + start)
    loss = SequentialFlowMatchingLoss(policy, replicas=REPLICAS, generator=torch.Generator().manual_seed(seed + start))
    if optimizer is None:
        adam = torch.optim.Adam(policy.parameters(), lr=LR)
        optimizer = (adam, make_scheduler(adam, warmup_steps=50, total_steps=LEARN_STEPS))
    adam, scheduler = optimizer
    for _ in range(steps):
        windows, _ = cue_windows(BATCH, WINDOW, H, data)
        adam.zero_grad()
        loss(windows)["loss_flow"].backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), GRAD_CLIP)
        adam.step()
        scheduler.step()
    return optimizer


@torch.no_grad()
def _last_frame_ratio(policy: RecastPolicy, gap: int = WINDOW - 1) -> float:
    """Last-frame loss / floor on 128 held-out windows whose decision frame lies ``gap`` frames after the cue."""
    windows, _ = cue_windows(128, gap + 1, H, torch.Generator().manual_seed(12345))
    loss = SequentialFlowMatchingLoss(policy, replicas=4, generator=torch.Generator().manual_seed(99))
    return float(loss(windows)["loss_last_frame"]) / FLOOR


@pytest.fixture(scope="module")
def trained():
    """{seed: (policy, ratio after LEARN_STEPS)}; seed 0 then continues to STABLE_STEPS."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny ops: a second thread only adds contention on a shared machine
    try:
        runs = {}
        for seed in SEEDS:
            policy = _policy("shared", seed)
            optimizer = _train(policy, seed, LEARN_STEPS)
            runs[seed] = (policy, _last_frame_ratio(policy), optimizer)
        logger.info("last-frame loss / floor after %d steps: %s", LEARN_STEPS,
                    {s: round(r[1], 4) for s, r in runs.items()})
        policy, _, optimizer = runs[0]
        _train(policy, 0, STABLE_STEPS - LEARN_STEPS, start=LEARN_STEPS, optimizer=optimizer)
        yield runs
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_memory_learns_the_last_frame_only_recall_on_every_seed(trained, record_property):
    ratios = {seed: ratio for seed, (_, ratio, _) in trained.items()}
    record_property("last_frame_over_floor", ratios)
    assert all(ratio <= 0.1 for ratio in ratios.values()), ratios


@pytest.mark.slow
def test_memory_stays_learned_without_a_guard_trip(trained):
    policy = trained[0][0]
    ratio = _last_frame_ratio(policy)
    logger.info("seed 0 after %d steps: %.4f of the floor, %d guard trips", STABLE_STEPS, ratio,
                policy.memory.num_guard_resets)
    assert policy.memory.num_guard_resets == 0
    assert ratio <= 0.1


@pytest.mark.slow
def test_recall_is_retained_beyond_the_training_window(trained, record_property):
    """Trained on T = 4, evaluated 4 and 8 frames after the cue."""
    policy = trained[0][0]
    ratios = {gap: _last_frame_ratio(policy, gap) for gap in (4, 8)}
    logger.info("retention (last-frame loss / floor by gap): %s", {g: round(r, 4) for g, r in ratios.items()})
    record_property("retention", ratios)
    assert ratios[4] <= 0.1 and ratios[8] <= 0.1, ratios


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured 0.345 of the floor at gap 16 (0.054 at 4, 0.081 at 8): the hard "
                   "task's recall fades past twice the training window (docs/results.md, issue 11)")
def test_recall_is_retained_16_frames_after_the_cue(trained):
    assert _last_frame_ratio(trained[0][0], 16) <= 0.1


@pytest.mark.slow
def test_matched_base_stays_at_the_cue_blind_floor():
    """The control: the same training without memory cannot recall the cue (so the tests above can fail)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        policy = _policy("none", 0)
        _train(policy, 0, LEARN_STEPS)
        ratio = _last_frame_ratio(policy)
    finally:
        torch.set_num_threads(threads)
    logger.info("Matched Base after %d steps: %.4f of the floor", LEARN_STEPS, ratio)
    assert ratio >= 1.0
