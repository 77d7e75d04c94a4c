"""Does a trained memory carry information on the real tasks? Teacher-forced loss, Full vs Reset.

For one checkpoint and its demo store: held-out episodes (the run's own split), windows of T calls
from the episode start (stride H, the memory recipe's windows), the same noise and flow times for
both conditions, and the flow loss per window position under

- ``full``: W_t as in training (one write per call, written from the policy's own generation);
- ``reset``: W_0 at every call (the write is skipped).

Memoryless arms get the same number in both columns. A memory that carries nothing the policy uses
gives ``reset - full`` ≈ 0 at every position; one that carries the task's progress gives a gap at
the calls where a memoryless policy is ambiguous. No simulator runs, so this takes seconds.

    python scripts/memory_use.py runs/demo/runs/memory/recast/checkpoints/last runs/demo/demos
    python scripts/memory_use.py CKPT STORE --window 16 --batches 8 --batch-size 8 --out runs/memory_use.json
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import torch

from recast_rl.checkpoint import load_policy, read_checkpoint_metadata
from recast_rl.data import DemoStore
from recast_rl.objectives import reduce_frame_losses, unroll
from recast_rl.train.setup import episode_groups, resolve_tasks, task_episodes, window_data

logger = logging.getLogger("memory_use")


def per_position_loss(policy, windows, *, replicas: int, seed: int, reset: bool) -> list[float]:
    """Mean flow loss at each window position [T] (generated writes, as in the memory recipe)."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        steps = unroll(policy, windows, replicas=replicas, write_source="generated", generator=generator,
                       reset_each_call=reset)
    return reduce_frame_losses(steps, windows)["loss_per_frame"].tolist()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("store")
    parser.add_argument("--window", type=int, default=16, help="T calls per window, from the episode start")
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--replicas", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="JSON with both curves")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    torch.set_num_threads(1)

    meta = read_checkpoint_metadata(args.checkpoint)
    train_cfg = meta["train_config"]
    policy = load_policy(args.checkpoint)
    store = DemoStore.open(args.store)
    task_map = resolve_tasks(store, {str(k): str(v) for k, v in (train_cfg["tasks"] or {}).items()} or None)
    split = store.split_episodes(train_cfg["val_fraction"], train_cfg["split_seed"])
    episodes = task_episodes(store, task_map, split.val)
    data = window_data(store, policy, window=args.window, batch_size=args.batch_size,
                       stride=policy.config.expert.chunk_size, anchor="start", strict_length=False,
                       episodes=episodes, generator=torch.Generator().manual_seed(args.seed),
                       balance_by=episode_groups(store, task_map, "task"))
    curves = {"full": [], "reset": []}
    for b in range(args.batches):
        windows = data.sample()
        for condition in curves:
            curves[condition].append(per_position_loss(policy, windows, replicas=args.replicas, seed=args.seed + b,
                                                       reset=condition == "reset"))
    mean = {c: torch.tensor(v).nanmean(0).tolist() for c, v in curves.items()}
    gap = [r - f for f, r in zip(mean["full"], mean["reset"], strict=True)]
    print(f"{args.checkpoint} ({train_cfg['memory']}, {train_cfg.get('memory_flavour')}), "
          f"{episodes.numel()} held-out episodes, {args.batches}x{args.batch_size} windows of T={args.window}")
    print("| position | " + " | ".join(str(t) for t in range(args.window)) + " | mean |")
    print("|---" * (args.window + 2) + "|")
    for name, row in (("full", mean["full"]), ("reset", mean["reset"]), ("reset - full", gap)):
        finite = [x for x in row if x == x]
        print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in row) + f" | {sum(finite) / len(finite):.4f} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"checkpoint": str(args.checkpoint), **mean, "gap": gap}, indent=1))


if __name__ == "__main__":
    main()
