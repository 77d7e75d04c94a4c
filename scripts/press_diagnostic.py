"""What a trained policy does on a button task, one line per policy call (docs/experiments/learning_to_press.md).

    python scripts/press_diagnostic.py CHECKPOINT ENV [--seeds 100000,100001] [--privileged-progress]
    python scripts/press_diagnostic.py CKPT ButtonSequence-T1 --task-kwargs '{program_in_state: false}'   # main job

Per call: the TCP position, the nearest button's xy distance, the deepest cap depression reached
during the chunk (m; a press registers at 0.008), the presses and progress so far, and whether the
arm is on its way back from its last correct press (the oracle's flag, ``ButtonTaskEnv.returning``).
Per episode: success, the closest xy approach to any button and the deepest depression. Runs the raw ManiSkill
env (state observations) with the policy's ``act`` interface, one thread.
"""

from __future__ import annotations

import argparse
import logging

import torch
import yaml

from recast_rl.checkpoint import load_policy
from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import make_base_env

logger = logging.getLogger("press_diagnostic")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("env")
    parser.add_argument("--seeds", default="100000,100001,100002")
    parser.add_argument("--privileged-progress", action="store_true")
    parser.add_argument("--task-kwargs", type=yaml.safe_load, default={},
                        help="the env config's task_kwargs, YAML (the main job's: '{program_in_state: false}')")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    policy.eval()
    cfg = load_env_config(args.env, {"obs_mode": "state", "privileged_progress": args.privileged_progress,
                                     "task_kwargs": args.task_kwargs})
    env = make_base_env(cfg)
    base = env._gym_env.unwrapped
    h = cfg.chunk_size
    for seed in map(int, args.seeds.split(",")):
        env.set_seed(seed)
        td = env.reset()
        policy.reset()
        closest, deepest, success = 1.0, 0.0, False
        for call in range(cfg.max_episode_steps // h):
            with torch.no_grad():
                obs = {k: td.get(k) for k in ("proprio", "task_state")}
                obs["instruction"] = str(td["instruction"])
                chunk = policy.act(obs)  # [H, d_a]
            depth = 0.0
            for action in chunk:
                td.set("action", action)
                td = env.step(td)["next"]
                depth = max(depth, float(base.button_depression().max()))
                tcp = base.agent.tcp.pose.p[0]
                dist = float((base.button_positions[0, :, :2] - tcp[:2]).norm(dim=-1).min())
                closest = min(closest, dist)
                if bool(td.get("done").any()):
                    break
            deepest = max(deepest, depth)
            logger.info("seed %d call %2d: tcp (%.3f, %.3f, %.3f) nearest button xy %.3f m, depth %.4f, presses %d, "
                        "progress %d, returning %d", seed, call, *tcp.tolist(), dist, depth, int(base.num_presses[0]),
                        int(base.progress[0]), int(base.returning[0]))
            if bool(td.get("done").any()):
                success = bool(td.get("success").any())
                break
        logger.info("seed %d: success %s, closest xy %.3f m, deepest depression %.4f m", seed, success, closest,
                    deepest)


if __name__ == "__main__":
    main()
