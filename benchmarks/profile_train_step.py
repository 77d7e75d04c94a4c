"""Where one training step's CPU time goes: ``torch.profiler`` over a few steps of one recipe (docs/results.md).

    python benchmarks/profile_train_step.py --preset demo --memory shared --batch 8 --window 16 --replicas 2 \
        --write-source generated --memory-flavour fast --steps 3

Builds the policy and windows as ``benchmarks/train_step.py`` does (random state windows, no camera),
runs one warm-up step and then ``--steps`` profiled ones, and prints the profiler's table by self CPU
time plus the step's wall time. One thread unless ``--threads`` says otherwise.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.profiler import ProfilerActivity, profile, record_function
from train_step import build, make_windows  # benchmarks/train_step.py: run as a script, this folder is on the path

from recast_rl.config import MEMORY_FLAVOURS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--memory", default="shared", choices=("none", "shared", "layer_local"))
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--window", type=int, default=16)
    parser.add_argument("--replicas", type=int, default=2)
    parser.add_argument("--write-source", default="generated", choices=("noised", "generated"))
    parser.add_argument("--memory-flavour", default="fast", choices=tuple(MEMORY_FLAVOURS))
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--rows", type=int, default=25)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile-step", action="store_true", help="the training loss's compile_step=True")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    bench_args = argparse.Namespace(cameras=0, image_size=64, replicas=args.replicas, write_source=args.write_source,
                                    memory_flavour=args.memory_flavour,
                                    compile_step=args.compile_step)
    device = torch.device("cpu")
    step, policy = build(args.preset, args.memory, bench_args, device)
    windows = make_windows(args.batch, args.window, policy.config.expert.chunk_size, 64, 0, device)
    step(windows)  # warm-up (and the compilation)
    step(windows)
    start = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(args.steps):
            with record_function("train_step"):
                step(windows)
    seconds = (time.perf_counter() - start) / args.steps
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows))
    print(f"{args.preset} {args.memory} B={args.batch} T={args.window} R={args.replicas} {args.write_source}: "
          f"{seconds * 1e3:.0f} ms per step under the profiler")


if __name__ == "__main__":
    main()
