"""Last-frame-only recall at longer budgets (docs/objectives.md, "Learning to remember").

    python scripts/recall_sweep.py SEED STEPS BASE_LR      # e.g. 1 1500 1.0; run seeds as parallel processes

Trains the tiny shared-memory policy on windows whose last frame's target is the frame-0 cue
(earlier targets 0), then Matched Base for min(STEPS, 1000) steps, printing the held-out
last-frame loss every 250 steps.
"""
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: tests/ holds the data
from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.policy import RecastPolicy
from tests.objectives.synthetic import ACTION_DIM, TASK_STATE_DIM, cue_windows

seed, steps, base_lr = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
torch.set_num_threads(1)
H, T, B, R, LR = 4, 4, 16, 2, 3e-3


@torch.no_grad()
def evaluate(policy):
    windows, _ = cue_windows(128, T, H, torch.Generator().manual_seed(12345))
    loss = SequentialFlowMatchingLoss(policy, replicas=4, generator=torch.Generator().manual_seed(99))
    return float(loss(windows)["loss_last_frame"])


for memory in ("shared", "none"):
    torch.manual_seed(seed)
    policy = RecastPolicy.from_preset("tiny", memory, action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                      base_lr=base_lr)
    data = torch.Generator().manual_seed(seed)
    loss = SequentialFlowMatchingLoss(policy, replicas=R, generator=torch.Generator().manual_seed(seed))
    opt = torch.optim.Adam(policy.parameters(), lr=LR, foreach=True)
    start = time.time()
    budget = steps if memory == "shared" else min(steps, 1000)
    for step in range(1, budget + 1):
        windows, _ = cue_windows(B, T, H, data)
        opt.zero_grad()
        loss(windows)["loss_flow"].backward()
        opt.step()
        if step % 250 == 0 or step == budget:
            print(f"seed {seed} {memory} step {step} last-frame {evaluate(policy):.4f} ({time.time()-start:.0f}s)",
                  flush=True)
