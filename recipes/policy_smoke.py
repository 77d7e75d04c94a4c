"""Policy smoke run: an untrained RecastVLA policy driving a real ManiSkill env through a Collector.

This is what ``make demo`` runs until the end-to-end job (demos → training → evaluation) lands.
It builds the env from ``envs/<env>.yaml``, sizes the policy from the env's specs, collects a few
policy calls with ``torchrl.collectors.Collector`` and prints, per call, whether it started an
episode and how far the fast state has moved from W_0 — the execution memory at work.

    python recipes/policy_smoke.py                       # PushCube, small preset, shared memory
    python recipes/policy_smoke.py --env ButtonSequence-T1 --memory layer_local --calls 12
"""

from __future__ import annotations

import argparse
import logging
import time

import torch

from recast_rl import keys
from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import attach_policy, make_env
from recast_rl.policy import RecastPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PushCube")
    parser.add_argument("--preset", default="small")
    parser.add_argument("--memory", default="shared", choices=["shared", "layer_local", "none"])
    parser.add_argument("--calls", type=int, default=8, help="policy calls to collect")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    torch.manual_seed(args.seed)

    started = time.perf_counter()
    cfg = load_env_config(args.env, {"obs_mode": "state"})
    env = make_env(cfg)
    policy = RecastPolicy.from_env(env, args.preset, args.memory, chunk_size=cfg.chunk_size).eval()
    attach_policy(env, cfg, policy)
    env.set_seed(args.seed)
    logging.info("env %s (%s), policy %s/%s with %d fast-state values per env, built in %.1f s", cfg.task_id,
                 cfg.obs_mode, args.preset, args.memory, policy.memory.num_state_values,
                 time.perf_counter() - started)

    from torchrl.collectors import Collector

    started = time.perf_counter()
    collector = Collector(env, policy, frames_per_batch=args.calls, total_frames=args.calls)
    batch = next(iter(collector)).reshape(-1)
    collector.shutdown()
    elapsed = time.perf_counter() - started

    is_init = batch[keys.IS_INIT].reshape(-1)
    steps = batch[("next", keys.STEP_COUNT)].reshape(-1)
    rows = [f"{'call':>4} {'is_init':>8} {'env steps':>10} {'|W_t - W_0|':>12} {'|W_t+1 - W_0|':>14}"]
    has_state = policy.memory.has_state
    before = policy.memory.drift(batch.get(keys.FAST_STATE)) if has_state else None
    after = policy.memory.drift(batch.get(keys.NEXT_FAST_STATE)) if has_state else None
    for t in range(batch.shape[0]):
        drift = f"{before[t]:>12.4f} {after[t]:>14.4f}" if has_state else f"{'-':>12} {'-':>14}"
        rows.append(f"{t:>4} {bool(is_init[t])!s:>8} {int(steps[t]):>10} {drift}")
    print("\n".join(rows))
    print(f"{args.calls} policy calls ({int(steps.max())} env steps max) in {elapsed:.1f} s")


if __name__ == "__main__":
    main()
