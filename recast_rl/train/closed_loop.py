"""Closed-loop success rate: the (EMA) policy rolled out in a real env through a TorchRL Collector."""

from __future__ import annotations

import copy
import math

import torch
from torchrl.collectors import Collector

from recast_rl import keys
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.factory import make_env
from recast_rl.policy import RecastPolicy


@torch.no_grad()
def closed_loop_success(env_cfg: EnvConfig, policy: RecastPolicy, *, episodes: int, seed: int) -> dict[str, float]:
    """Roll a CPU copy of ``policy`` out for ``episodes`` episodes of ``make_env(env_cfg, policy)``.

    The copy draws its generation noise from its own generator (seeded by ``seed``), so an
    evaluation never moves the training RNGs. Returns ``{"success_rate", "episodes", "calls"}``;
    an episode succeeds when ``("next", "success")`` is true at its last policy call.
    """
    if episodes < 1:
        raise ValueError(f"eval.episodes={episodes} is invalid: expected an int >= 1")
    actor = copy.deepcopy(policy).cpu().eval()
    actor.noise_generator = torch.Generator().manual_seed(seed)
    env = make_env(env_cfg, actor)
    env.set_seed(seed)
    calls_per_episode = math.ceil(env_cfg.max_episode_steps / env_cfg.chunk_size)
    collector = Collector(env, actor, frames_per_batch=calls_per_episode,
                          total_frames=calls_per_episode * (episodes + 1))
    successes, finished, calls = 0, 0, 0
    try:
        for batch in collector:
            batch = batch.reshape(-1)  # [calls]
            done = batch.get(("next", keys.DONE)).reshape(-1)  # [calls]
            success = batch.get(("next", keys.SUCCESS)).reshape(-1)  # [calls]
            for i in done.nonzero().flatten().tolist():
                if finished < episodes:
                    successes += int(success[i])
                    finished += 1
            calls += batch.shape[0]
            if finished >= episodes:
                break
    finally:
        collector.shutdown()
        env.close()
    if finished < episodes:
        raise RuntimeError(f"closed-loop eval finished {finished}/{episodes} episodes in {calls} policy calls")
    return {"success_rate": successes / episodes, "episodes": float(episodes), "calls": float(calls)}
