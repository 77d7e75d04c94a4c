"""Learning to remember through the objective (slow): recall of a frame-0 cue and its retention.

Synthetic windows (``tests/objectives/synthetic.py``): frame 0's task state shows a ±1 cue, later
frames show 0 and the same instruction, so a policy without memory sees the same input at every
later frame. The chunk target is the cue at every frame after frame 0 (frame 0's is 0). On the
``tiny`` preset with η_0 = 1.0 (``base_lr``; the preset's 0.1 learns too slowly for this budget,
see docs/objectives.md "Learning to remember"), shared memory and Matched Base are each trained
for ``STEPS`` Adam steps of ``BATCH`` windows (T = 4, R = 2).

Baseline: the policy-independent floor of any cue-blind predictor, which Matched Base is (its input
at a later frame does not depend on the cue): the Bayes-optimal flow-matching loss for a target
that is +c or -c with equal odds, estimated by Monte Carlo with the paper's τ schedule. A trained
Matched Base can only lie above it (measured: docs/objectives.md), so "shared < 10% of the floor"
implies "shared < 10% of Matched Base" without spending a second training run.

The figures are logged; run with ``-o log_cli=true --log-cli-level=INFO`` to see them.
"""

import logging

import pytest
import torch

from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.policy import RecastPolicy
from tests.objectives.synthetic import ACTION_DIM, TASK_STATE_DIM, cue_blind_floor, cue_windows

logger = logging.getLogger(__name__)

H, WINDOW, STEPS, BATCH, REPLICAS, LR = 4, 4, 300, 16, 2, 3e-3
OVERRIDES = dict(base_lr=1.0)  # η_0; read_gate_init and everything else stay at the preset's values
GAPS = (4, 8, 16)


def _train(memory: str, seed: int = 0) -> RecastPolicy:
    torch.manual_seed(seed)
    policy = RecastPolicy.from_preset("tiny", memory, action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                      **OVERRIDES)
    data = torch.Generator().manual_seed(seed)
    loss = SequentialFlowMatchingLoss(policy, replicas=REPLICAS, generator=torch.Generator().manual_seed(seed))
    optimizer = torch.optim.Adam(policy.parameters(), lr=LR, foreach=True)
    for _ in range(STEPS):
        windows, _ = cue_windows(BATCH, WINDOW, H, data, every_frame=True)
        optimizer.zero_grad()
        loss(windows)["loss_flow"].backward()
        optimizer.step()
    return policy


@torch.no_grad()
def _last_frame_loss(policy: RecastPolicy, gap: int, write_source: str = "noised") -> float:
    """Last-frame loss on 128 held-out windows whose decision frame lies ``gap`` frames after the cue."""
    windows, _ = cue_windows(128, gap + 1, H, torch.Generator().manual_seed(12345), every_frame=True)
    loss = SequentialFlowMatchingLoss(policy, replicas=4, write_source=write_source,
                                      generator=torch.Generator().manual_seed(99))
    return float(loss(windows)["loss_last_frame"])


@pytest.fixture(scope="module")
def shared_policy():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny ops: a second thread only adds contention on a shared machine
    try:
        yield _train("shared")
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_shared_memory_recalls_the_frame_zero_cue_at_the_last_frame(shared_policy, record_property):
    shared, floor = _last_frame_loss(shared_policy, WINDOW - 1), cue_blind_floor(H * ACTION_DIM)
    logger.info("last-frame loss at T=%d: shared %.4f, cue-blind floor %.4f (ratio %.3f)", WINDOW, shared, floor,
                shared / floor)
    record_property("last_frame_loss", {"shared": shared, "cue_blind_floor": floor})
    assert shared < 0.1 * floor


@pytest.mark.slow
def test_recall_is_retained_beyond_the_training_window(shared_policy, record_property):
    """Trained on T=4 windows, evaluated with 4, 8 and 16 frames between cue and decision."""
    floor = cue_blind_floor(H * ACTION_DIM)
    figures = {}
    for gap in GAPS:
        figures[("noised", gap)] = _last_frame_loss(shared_policy, gap)
        figures[("generated", gap)] = _last_frame_loss(shared_policy, gap, "generated")
    logger.info("retention (floor %.4f): %s", floor, {f"{m}@{g}": round(v, 4) for (m, g), v in figures.items()})
    record_property("retention", {f"{m}@{g}": v for (m, g), v in figures.items()})
    for (source, gap), value in figures.items():
        assert value < 0.1 * floor, (source, gap)
