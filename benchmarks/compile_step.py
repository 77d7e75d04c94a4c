"""The training step eager vs through ``torch.compile`` (``compile_step``), side by side, per recipe.

For each of the main job's recipes at one preset, two copies of the same policy (same seed, same
windows) train one step at a time, interleaved (eager, compiled, compiled, eager, ...), after a
warm-up that pays the compilation. Prints the compilation time (the compiled copy's first step minus
the eager first step), the median step of each and their ratio (eager / compiled: above 1 means the
compiled step is faster), and how many steps it takes the compiled run to win back its compilation.

    python benchmarks/compile_step.py                                 # demo preset, the main job's recipes
    python benchmarks/compile_step.py --recipes memory --repeats 30 --threads 1
    python benchmarks/compile_step.py --data demos/buttons --recipes memory decision --state-token joint

Without ``--data`` the windows are random and the same at every step (``benchmarks/train_step.py``'s
``make_windows``, state observations only), so the step is the recipe's shapes, not a demo store's padding.
With ``--data`` (a demo store) the policy is sized from the store and every step draws new windows of it, as
the recipe's training does (``SAMPLING``: the memory recipes from the episode start with short episodes
padded), the same windows for both copies: instruction lengths and unroll lengths vary from step to step.
The last columns give the slowest compiled step after the warm-up (a step that compiles again shows there)
and the graphs compiled after the warm-up (0 when the compiled step holds one shape for every batch).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch._dynamo.utils import counters
from train_step import build, make_windows  # benchmarks/train_step.py: run as a script, this folder is on the path

from recast_rl.data import DemoStore
from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.train.setup import install_normalization, policy_for_store, window_data

Step = Callable[[TensorDictBase], None]

# the main job's recipes (recipes/configs/demo.yaml + budget/small.yaml): memory, B, T, R, flavour
RECIPES = {
    "decision": ("none", 32, 1, 4, "paper"),      # matched_base, oracle
    "memory": ("shared", 8, 16, 2, "fast"),       # recast (layer_local: --recipes memory_local)
    "memory_local": ("layer_local", 8, 16, 2, "fast"),
    "paper": ("shared", 8, 4, 4, "paper"),        # recast_paper
}
# each recipe's windows of a demo store (recipes/configs/recipe/*.yaml; decision: one frame at each policy call):
# stride (None: H), anchor, strict_length
SAMPLING = {
    "decision": (None, "call", True),
    "memory": (None, "start", False),
    "memory_local": (None, "start", False),
    "paper": (1, "random", True),
}


def store_steps(store: DemoStore, recipe: str, preset: str, batch: int,
                state_token: str) -> tuple[dict[bool, Step], Callable[[], TensorDictBase]]:
    """An eager and a compiled training step of two same-seed policies sized from ``store``, and a draw of
    new [B, T] windows from it, sampled as ``recipe`` samples them (``SAMPLING``)."""
    memory, _, window, replicas, flavour = RECIPES[recipe]
    stride, anchor, strict_length = SAMPLING[recipe]
    steps = {}
    for compiled in (False, True):
        torch.manual_seed(0)
        policy = policy_for_store(store, preset, memory, memory_flavour=flavour,
                                  encoder={"state_token": state_token})
        episodes = torch.arange(store.num_episodes)
        install_normalization(policy, store, episodes)
        loss = SequentialFlowMatchingLoss(policy, replicas=replicas, compile_step=compiled,
                                          generator=torch.Generator().manual_seed(0))
        steps[compiled] = optimised(loss, torch.optim.Adam(policy.parameters(), lr=1e-4))
    chunk = policy.config.expert.chunk_size
    data = window_data(store, policy, window=window, batch_size=batch, stride=stride or chunk, anchor=anchor,
                       strict_length=strict_length, episodes=episodes, generator=torch.Generator().manual_seed(0))
    return steps, data.sample


def optimised(loss: SequentialFlowMatchingLoss, optimizer: torch.optim.Optimizer) -> Step:
    def step(windows: TensorDictBase) -> None:
        optimizer.zero_grad(set_to_none=False)
        loss(windows)["loss_flow"].backward()
        optimizer.step()

    return step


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
    parser.add_argument("--data", type=Path, default=None,
                        help="a demo store: new windows of it at every step (default: fixed random windows)")
    parser.add_argument("--state-token", default="separate", choices=("separate", "joint"),
                        help="the encoder's state_token, with --data")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    store = None if args.data is None else DemoStore.open(args.data)
    source = "random windows" if store is None else f"windows of {args.data} ({store.num_episodes} episodes)"
    print(f"torch {torch.__version__}, CPU, {args.threads} thread(s), preset {args.preset}, "
          f"{args.repeats} interleaved repeats, {source}")
    header = (f"{'recipe':<13}{'memory':<12}{'B':>3}{'T':>4}{'R':>3}{'compile s':>11}{'eager ms':>10}"
              f"{'compiled ms':>13}{'eager/compiled':>16}{'break-even steps':>18}{'slowest compiled ms':>21}"
              f"{'graphs after':>14}")
    print(header)
    print("-" * len(header))
    for name in args.recipes:
        memory, batch, window, replicas, flavour = RECIPES[name]
        batch = args.batch or batch
        if store is None:
            steps = {}
            for compiled in (False, True):
                bench = argparse.Namespace(cameras=0, image_size=64, replicas=replicas, write_source="noised",
                                           compile_step=compiled, memory_flavour=flavour)
                steps[compiled], policy = build(args.preset, memory, bench, device)
            windows = make_windows(batch, window, policy.config.expert.chunk_size, 64, 0, device)

            def draw(windows: TensorDictBase = windows) -> TensorDictBase:
                return windows
        else:
            steps, draw = store_steps(store, name, args.preset, batch, args.state_token)
        windows = draw()
        first = {compiled: timed(step, windows) for compiled, step in steps.items()}
        for step in steps.values():  # second step: Adam state allocated, compiled graphs warm
            step(windows)
        warm_graphs = counters["stats"]["unique_graphs"]
        times: dict[bool, list[float]] = {False: [], True: []}
        for i in range(args.repeats):
            windows = draw()
            for compiled in ((False, True) if i % 2 == 0 else (True, False)):
                times[compiled].append(timed(steps[compiled], windows))
        graphs_after = counters["stats"]["unique_graphs"] - warm_graphs
        eager, fast = (statistics.median(times[c]) for c in (False, True))
        compile_s = first[True] - first[False]
        break_even = f"{compile_s / (eager - fast):.0f}" if eager > fast else "never"
        print(f"{name:<13}{memory:<12}{batch:>3}{window:>4}{replicas:>3}{compile_s:>11.1f}{eager * 1e3:>10.1f}"
              f"{fast * 1e3:>13.1f}{eager / fast:>16.2f}{break_even:>18}{max(times[True]) * 1e3:>21.1f}"
              f"{graphs_after:>14}", flush=True)


if __name__ == "__main__":
    main()
