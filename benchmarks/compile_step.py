"""The training step eager vs through ``torch.compile`` (``compile_step``), side by side, per recipe.

For each of the main job's recipes at one preset, two copies of the same policy (same seed, same
windows) train one step at a time, interleaved (eager, compiled, compiled, eager, ...), after a
warm-up that pays the compilation. Prints the compilation time (the compiled copy's first step minus
the eager first step), the median step of each and their ratio (eager / compiled: above 1 means the
compiled step is faster), and how many steps it takes the compiled run to win back its compilation.

    python benchmarks/compile_step.py                                 # demo preset, the main job's recipes
    python benchmarks/compile_step.py --recipes memory --repeats 30 --threads 1

The windows are random (``benchmarks/train_step.py``'s ``make_windows``, state observations only), so the
step is the recipe's shapes, not a demo store's padding.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from train_step import build, make_windows  # benchmarks/train_step.py: run as a script, this folder is on the path

# the main job's recipes (recipes/configs/demo.yaml + budget/small.yaml): memory, B, T, R, flavour
RECIPES = {
    "decision": ("none", 32, 1, 4, "paper"),      # matched_base, oracle
    "memory": ("shared", 8, 16, 2, "fast"),       # recast (layer_local: --recipes memory_local)
    "memory_local": ("layer_local", 8, 16, 2, "fast"),
    "paper": ("shared", 8, 4, 4, "paper"),        # recast_paper
}


def timed(step, windows) -> float:
    start = time.perf_counter()
    step(windows)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--recipes", nargs="+", default=list(RECIPES), choices=tuple(RECIPES))
    parser.add_argument("--batch", type=int, default=None, help="windows per step for every recipe (default: its own)")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    print(f"torch {torch.__version__}, CPU, {args.threads} thread(s), preset {args.preset}, "
          f"{args.repeats} interleaved repeats")
    header = (f"{'recipe':<13}{'memory':<12}{'B':>3}{'T':>4}{'R':>3}{'compile s':>11}{'eager ms':>10}"
              f"{'compiled ms':>13}{'eager/compiled':>16}{'break-even steps':>18}")
    print(header)
    print("-" * len(header))
    for name in args.recipes:
        memory, batch, window, replicas, flavour = RECIPES[name]
        batch = args.batch or batch
        steps = {}
        for compiled in (False, True):
            bench = argparse.Namespace(cameras=0, image_size=64, replicas=replicas, write_source="noised",
                                       compile_step=compiled, memory_flavour=flavour)
            steps[compiled], policy = build(args.preset, memory, bench, device)
        windows = make_windows(batch, window, policy.config.expert.chunk_size, 64, 0, device)
        first = {compiled: timed(step, windows) for compiled, step in steps.items()}
        for step in steps.values():  # second step: Adam state allocated, compiled graphs warm
            step(windows)
        times: dict[bool, list[float]] = {False: [], True: []}
        for i in range(args.repeats):
            for compiled in ((False, True) if i % 2 == 0 else (True, False)):
                times[compiled].append(timed(steps[compiled], windows))
        eager, fast = (statistics.median(times[c]) for c in (False, True))
        compile_s = first[True] - first[False]
        break_even = f"{compile_s / (eager - fast):.0f}" if eager > fast else "never"
        print(f"{name:<13}{memory:<12}{batch:>3}{window:>4}{replicas:>3}{compile_s:>11.1f}{eager * 1e3:>10.1f}"
              f"{fast * 1e3:>13.1f}{eager / fast:>16.2f}{break_even:>18}", flush=True)


if __name__ == "__main__":
    main()
