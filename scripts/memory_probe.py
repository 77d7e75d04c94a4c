"""What does a trained memory count on the button demos: presses or calls?

On expert demos the call index and the presses so far move together, so a memory that only counts
its updates (a clock) lowers the loss almost as much as one that records presses, and only the
second helps a closed-loop policy that is slower than the expert. The episodes' own timing varies
(77-99 expert steps), which separates the two: at the same call index, episodes differ in progress.

For every demo episode (windows of T calls from the start, stride H, writes from the policy's own
generation, as in the memory recipe), W_t (the state call t reads) is flattened; the label is the
progress at that frame, read from the privileged store of the same episodes (its task state ends
with the progress one-hot; `EnvConfig.privileged_progress`). Linear probes (``progress_probe``'s
ridge), episodes split into train and test, test accuracy of the rounded count from:

- W_t;  - the call index alone (one-hot);  - W_t plus the call index.

A clock gives W_t ≈ call index and W_t + call index ≈ call index; a press record gives both above it.

    python scripts/memory_probe.py runs/exp/recast_tiny/checkpoints/best runs/demo/demos runs/demo/demos_privileged
"""

from __future__ import annotations

import argparse
import logging

import torch

from recast_rl.checkpoint import load_policy
from recast_rl.data import DemoStore
from recast_rl.evaluation.probe import ridge_predict
from recast_rl.model.memory import FAST_STATE_FIELDS
from recast_rl.objectives import unroll
from recast_rl.train.setup import window_data

PROGRESS_SLOTS = 5  # the privileged task state's progress one-hot (ButtonTaskEnv)


def states_and_labels(policy, store: DemoStore, privileged: DemoStore, *, window: int, batches: int,
                      batch_size: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """W_t [N, S], progress [N], call index [N] and episode id [N] over valid calls of sampled windows."""
    stride = policy.config.expert.chunk_size
    data = window_data(store, policy, window=window, batch_size=batch_size, stride=stride, anchor="start",
                       strict_length=False, episodes=torch.arange(store.num_episodes),
                       generator=torch.Generator().manual_seed(seed))
    progress_frames = privileged.frames(["task_state"])["task_state"][:, -PROGRESS_SLOTS:].argmax(-1)  # [rows]
    feats, labels, calls, episodes = [], [], [], []
    generator = torch.Generator().manual_seed(seed + 1)
    for _ in range(batches):
        windows = data.sample()
        with torch.no_grad():
            steps = unroll(policy, windows, replicas=1, write_source="generated", generator=generator)
        valid = windows.get(("collector", "mask"))  # [B, T]
        rows = windows.get("index")  # [B, T] store rows (the same in both stores: same episodes, same seeds)
        for t, step in enumerate(steps):
            state = torch.cat([step.state.get(k).reshape(valid.shape[0], -1) for k in FAST_STATE_FIELDS], -1)
            keep = valid[:, t]
            feats.append(state[keep])
            labels.append(progress_frames[rows[keep, t]])
            calls.append(torch.full((int(keep.sum()),), t))
            episodes.append(windows.get("episode")[keep, t])
    return torch.cat(feats).double(), torch.cat(labels).double(), torch.cat(calls), torch.cat(episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("store")
    parser.add_argument("privileged_store")
    parser.add_argument("--window", type=int, default=13)
    parser.add_argument("--batches", type=int, default=16)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--ridge", type=float, default=1e-2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO)
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    store, privileged = DemoStore.open(args.store), DemoStore.open(args.privileged_store)
    if store.num_rows != privileged.num_rows:
        raise ValueError(f"{args.store} holds {store.num_rows} rows, {args.privileged_store} {privileged.num_rows}: "
                         "expected the same episodes (demo.py collects both from the same seeds)")
    x, y, call, episode = states_and_labels(policy, store, privileged, window=args.window, batches=args.batches,
                                            batch_size=args.batch_size, seed=args.seed)
    ids = episode.unique()
    test_ids = ids[torch.randperm(len(ids), generator=torch.Generator().manual_seed(args.seed))[: len(ids) // 3]]
    test = torch.isin(episode, test_ids)
    train = ~test
    x_call = torch.nn.functional.one_hot(call, int(call.max()) + 1).double()

    def accuracy(features: torch.Tensor) -> float:
        pred = ridge_predict(features[train], y[train], features[test], args.ridge)
        return float((pred.round() == y[test]).double().mean())

    varied = [t for t in call.unique().tolist() if y[call == t].unique().numel() > 1]
    print(f"{args.checkpoint}: {int(train.sum())} train / {int(test.sum())} test calls "
          f"({len(ids) - len(test_ids)} / {len(test_ids)} episodes); progress varies at fixed call index at "
          f"calls {varied}")
    print("| probe features | test accuracy of the press count |")
    print("|---|---|")
    if policy.memory.has_state:
        print(f"| W_t | {accuracy(x):.3f} |")
    print(f"| call index | {accuracy(x_call):.3f} |")
    if policy.memory.has_state:
        print(f"| W_t + call index | {accuracy(torch.cat([x, x_call], -1)):.3f} |")
    majority = torch.mode(y[train]).values
    print(f"| majority count | {float((y[test] == majority).double().mean()):.3f} |")


if __name__ == "__main__":
    main()
