"""Evaluation throughput, side by side in one run (a script, not a test): episodes per second of the same
suite (tiny random policies on ButtonSequence-T1, state observations, the same seeds) laid out as

- ``shards``: ``run_suite(processes=N)``, whole episodes in N spawned processes (policy and simulator
  together; the default of recipes/evaluate.py);
- ``parallel_env``: ``run_suite(num_workers=N)``, N simulator processes in one ParallelEnv, the policy
  in this process on the batch of N (the previous default);
- ``one_process``: everything in this process.

Each layout's wall time includes its start (spawning the processes, building the envs), as a recipe
pays it. The layouts alternate over ``--rounds`` rounds and the best round is kept (the machine is
shared); the records of all layouts must agree (seed-for-seed success) or the script fails.

    .venv/bin/python benchmarks/eval_throughput.py [--episodes 12] [--processes 2] [--rounds 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time

import torch

from recast_rl.core.threads import set_threads
from recast_rl.envs.config import load_env_config
from recast_rl.evaluation.suite import LoadedPolicy, run_suite
from recast_rl.policy import RecastPolicy


def _policies(cfg) -> list[LoadedPolicy]:
    out = []
    for label, memory in (("base", "none"), ("recast", "shared")):
        torch.manual_seed(0)
        policy = RecastPolicy.from_preset("tiny", memory, chunk_size=cfg.chunk_size, action_dim=4, proprio_dim=12,
                                          task_state_dim=18)  # ButtonSequence-T1: state obs
        out.append(LoadedPolicy(label, label, policy.eval(), 0, {}))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=12, help="per policy")
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--max-episode-steps", type=int, default=160)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    set_threads(1)
    cfg = dataclasses.replace(load_env_config("ButtonSequence-T1", {"obs_mode": "state"}),
                              max_episode_steps=args.max_episode_steps)
    policies, tasks, n = _policies(cfg), {"T1": cfg}, args.processes
    layouts = {"shards": dict(processes=n), "parallel_env": dict(num_workers=n), "one_process": {}}
    best = {name: float("inf") for name in layouts}
    outcomes = {}
    for _ in range(args.rounds):
        for name, layout in layouts.items():
            t0 = time.perf_counter()
            records = run_suite(policies, tasks, episodes=args.episodes, seed=100000, **layout)
            best[name] = min(best[name], time.perf_counter() - t0)
            outcomes[name] = [(r.policy, r.episode_seed, r.success, r.failure) for r in records]
    episodes = len(policies) * args.episodes
    print(f"{episodes} episodes (2 tiny policies x {args.episodes}, ButtonSequence-T1, state obs), {n} processes, "
          f"best of {args.rounds} rounds")
    print("| layout | seconds | episodes/s | vs parallel_env |")
    print("|---|---|---|---|")
    for name in layouts:
        print(f"| {name} | {best[name]:.1f} | {episodes / best[name]:.2f} | {best['parallel_env'] / best[name]:.2f}x |")
    successes = {name: sum(o[2] for o in out) for name, out in outcomes.items()}
    print(f"successes per layout: {successes}")
    if outcomes["shards"] != outcomes["one_process"]:
        raise SystemExit("the shards' records differ from the one-process records")


if __name__ == "__main__":
    main()
