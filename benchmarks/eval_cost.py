"""Where an evaluation episode's time goes: policy call vs one H-step chunk of env steps, one in-process env,
and the policy call's cost at batch 1 / 2 / 8 / 16 (docs/experiments/env_throughput.md, "Evaluation speed"); with
``--collector-episodes N``, first the CPU time per call of ``evaluate_episodes`` (the evaluation's own path: a
TorchRL Collector) over N episodes, twice, against which the main job's per-call CPU time is read
(docs/experiments/main_job_history.md, "The same job at f75f83b").

    python benchmarks/eval_cost.py CHECKPOINT [--task ButtonSequence-T1] [--calls 60] [--collector-episodes 10]
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs.utils import step_mdp

from recast_rl import keys
from recast_rl.checkpoint import load_policy
from recast_rl.envs.config import load_env_config
from recast_rl.evaluation.conditions import StateConditionPolicy
from recast_rl.evaluation.rollout import evaluate_episodes, make_eval_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("--task", default="ButtonSequence-T1")
    parser.add_argument("--calls", type=int, default=60)
    parser.add_argument("--collector-episodes", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint).eval()
    cfg = load_env_config(args.task, {"obs_mode": "state"})
    if args.collector_episodes:
        evaluate_episodes(policy, cfg, task=args.task, policy_label="p", episodes=1, seed=100000)  # warm-up
        for _ in range(2):
            t0 = time.process_time()
            records = evaluate_episodes(policy, cfg, task=args.task, policy_label="p",
                                        episodes=args.collector_episodes, seed=100000)
            calls = sum(r.calls for r in records)
            print(f"evaluate_episodes: {calls} calls, {1e3 * (time.process_time() - t0) / calls:.1f} ms of CPU/call")
    env = make_eval_env(cfg, policy, seed=100000)
    actor = StateConditionPolicy(policy, "full")
    td, policy_s, env_s = env.reset(), 0.0, 0.0
    with torch.no_grad():
        for _ in range(args.calls):
            t0 = time.perf_counter()
            td = actor(td)
            t1 = time.perf_counter()
            td = env.step(td)
            env_s, policy_s = env_s + time.perf_counter() - t1, policy_s + t1 - t0
            td = env.reset() if bool(td.get(("next", keys.DONE))) else step_mdp(td)
        print(f"{args.calls} calls: policy {1e3 * policy_s / args.calls:.1f} ms/call, "
              f"env chunk {1e3 * env_s / args.calls:.1f} ms/call (H={cfg.chunk_size})")
        for batch in (1, 2, 8, 16):
            batched = td.expand(batch).clone() if batch > 1 else td
            actor(batched)
            t0 = time.perf_counter()
            for _ in range(10):
                actor(batched)
            print(f"policy batch {batch}: {1e3 * (time.perf_counter() - t0) / 10:.1f} ms/call")
    env.close()


if __name__ == "__main__":
    main()
