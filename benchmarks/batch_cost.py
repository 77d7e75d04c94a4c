"""What a window costs in the main job's memory-recipe step at several batch sizes, side by side ("fewer,
larger batches", docs/results.md). If a step of 2B windows costs well under twice a step of B, the same frames
train in fewer, cheaper steps.

One policy per batch size (same seed), each stepped in turn (rotating order) after a warm-up that pays
the compilation; random state windows of the recipe's shape (``benchmarks/train_step.py``'s
``make_windows``: T = 16, R = 2, noised writes, the ``fast`` flavour). Prints the median step, the
median per window and each batch's per-window cost relative to the first batch's.

    python benchmarks/batch_cost.py --batches 8 16 --repeats 10 --compile-step
    python benchmarks/batch_cost.py --batches 8 16 32 --memory layer_local
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from train_step import build, make_windows  # benchmarks/train_step.py: run as a script, this folder is on the path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--memory", default="shared", choices=("none", "shared", "layer_local"))
    parser.add_argument("--batches", type=int, nargs="+", default=[8, 16])
    parser.add_argument("--window", type=int, default=16)
    parser.add_argument("--replicas", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--compile-step", action="store_true", help="the step through torch.compile (compile_step)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    bench = argparse.Namespace(cameras=0, image_size=64, replicas=args.replicas, write_source="noised",
                               compile_step=args.compile_step, memory_flavour="fast")
    steps, windows = {}, {}
    for batch in args.batches:
        steps[batch], policy = build(args.preset, args.memory, bench, device)
        windows[batch] = make_windows(batch, args.window, policy.config.expert.chunk_size, 64, 0, device)
        for _ in range(2):  # compilation, then Adam's state
            steps[batch](windows[batch])
    times: dict[int, list[float]] = {batch: [] for batch in args.batches}
    for i in range(args.repeats):
        order = args.batches[i % len(args.batches):] + args.batches[:i % len(args.batches)]
        for batch in order:
            start = time.perf_counter()
            steps[batch](windows[batch])
            times[batch].append(time.perf_counter() - start)
    print(f"preset {args.preset}, memory {args.memory}, T={args.window}, R={args.replicas}, "
          f"compile_step={args.compile_step}, {args.threads} thread(s), {args.repeats} rotating repeats")
    print(f"{'B':>4}{'ms/step':>10}{'ms/window':>11}{'per window vs B=' + str(args.batches[0]):>22}")
    first = statistics.median(times[args.batches[0]]) / args.batches[0]
    for batch in args.batches:
        step = statistics.median(times[batch])
        print(f"{batch:>4}{step * 1e3:>10.1f}{step / batch * 1e3:>11.2f}{step / batch / first:>22.3f}")


if __name__ == "__main__":
    main()
