"""CPU time of camera envs built one after another, with and without the held render context (a script).

What an evaluation's video episodes do: build a rendered env for a task, reset, run a few chunks, close;
then the next task. "released" drops the held context after each env (``release_render_contexts``,
what every video episode paid before ``recast_rl/envs/render_context.py``), "held" keeps it. The
variants alternate over ``--rounds``; each round releases first, so both start from a cold renderer,
and the round's first env pays the renderer's construction in both. CPU seconds per env (median over
rounds) and the ratio:

    .venv/bin/python benchmarks/render_context.py [--tasks ButtonSequence-T1 ButtonSequence-T2 ...] [--rounds 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import statistics
import time

import torch

from recast_rl import keys
from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import make_env
from recast_rl.envs.render_context import release_render_contexts


def camera_env_seconds(task: str, calls: int, camera: int) -> float:
    """CPU seconds to build ``task`` with a ``camera``-pixel camera, reset it, run ``calls`` chunks and close it."""
    cfg = load_env_config(task, {"obs_mode": "rgb+state"})
    cfg = dataclasses.replace(cfg, camera_size=(camera, camera))
    start = time.process_time()
    env = make_env(cfg)
    td = env.reset()
    chunk = torch.zeros(cfg.chunk_size, env.base_env.action_spec.shape[-1])  # [H, d_a]
    for _ in range(calls):
        _, td = env.step_and_maybe_reset(td.set(keys.ACTION, chunk))
    env.close()
    return time.process_time() - start


def one_round(tasks: list[str], calls: int, camera: int, held: bool) -> list[float]:
    release_render_contexts()
    gc.collect()
    seconds = []
    for task in tasks:
        seconds.append(camera_env_seconds(task, calls, camera))
        if not held:
            release_render_contexts()
            gc.collect()
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["ButtonSequence-T1", "ButtonSequence-T2", "ButtonSequence-T3"])
    parser.add_argument("--calls", type=int, default=5, help="policy calls (chunks) per env")
    parser.add_argument("--camera", type=int, default=128, help="camera size (the evaluation's videos: 128)")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    runs: dict[str, list[list[float]]] = {"released": [], "held": []}
    for _ in range(args.rounds):
        for variant in runs:
            runs[variant].append(one_round(args.tasks, args.calls, args.camera, held=variant == "held"))
    print(f"\n## {len(args.tasks)} camera envs in a row ({args.camera}x{args.camera}, {args.calls} calls each), "
          f"CPU s, median of {args.rounds} rounds")
    print("| env | " + " | ".join(args.tasks) + " | total |\n|---|" + "---:|" * (len(args.tasks) + 1))
    totals = {}
    for variant, rounds in runs.items():
        per_env = [statistics.median(r[i] for r in rounds) for i in range(len(args.tasks))]
        totals[variant] = statistics.median(sum(r) for r in rounds)
        print(f"| {variant} | " + " | ".join(f"{s:.2f}" for s in per_env) + f" | {totals[variant]:.2f} |")
    print(f"\nheld / released (total): {totals['held'] / totals['released']:.3f}")


if __name__ == "__main__":
    main()
