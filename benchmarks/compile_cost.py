"""Where a ``compile_step`` compilation's time goes: one memory-recipe step at the demo preset, compiled.

    python benchmarks/compile_cost.py                          # shared memory, inductor's default compile threads
    python benchmarks/compile_cost.py --compile-threads 1      # kernels compiled in this process, no worker pool

Builds the step as ``benchmarks/compile_step.py`` does (the main job's memory recipe: B = 8, T = 16,
R = 2, noised writes, ``fast`` flavour, random state windows), clears nothing (point
``TORCHINDUCTOR_CACHE_DIR`` at an empty folder for a cold compilation), runs the first step and
prints its wall time, the process CPU time it used (this process only; inductor's compile workers are
other processes) and dynamo's per-phase compile times.
"""

from __future__ import annotations

import argparse
import time

import torch
from train_step import build, make_windows  # benchmarks/train_step.py: run as a script, this folder is on the path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--memory", default="shared", choices=("shared", "layer_local"))
    parser.add_argument("--compile-threads", type=int, default=None,
                        help="torch._inductor.config.compile_threads (default: inductor's own)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.compile_threads is not None:
        torch._inductor.config.compile_threads = args.compile_threads
    bench = argparse.Namespace(cameras=0, image_size=64, replicas=2, write_source="noised",
                               compile_step=True, memory_flavour="fast")
    step, policy = build("demo", args.memory, bench, torch.device("cpu"))
    windows = make_windows(8, 16, policy.config.expert.chunk_size, 64, 0, torch.device("cpu"))
    wall, cpu = time.perf_counter(), time.process_time()
    step(windows)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    start = time.perf_counter()
    step(windows)
    print(f"compile_threads={torch._inductor.config.compile_threads}: first step {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"in this process; second step {time.perf_counter() - start:.3f} s")
    print(torch._dynamo.utils.compile_times(repr="str"))


if __name__ == "__main__":
    main()
