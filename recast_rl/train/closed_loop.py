"""Closed-loop success rate during training: the (EMA) policy rolled out in a real env through the
evaluation's collector rollouts (:func:`recast_rl.evaluation.rollout.evaluate_episodes`)."""

from __future__ import annotations

import copy

import torch

from recast_rl.envs.config import EnvConfig
from recast_rl.evaluation.metrics import warn_clipped_actions
from recast_rl.evaluation.rollout import evaluate_episodes
from recast_rl.policy import RecastPolicy


@torch.no_grad()
def closed_loop_success(env_cfg: EnvConfig, policy: RecastPolicy, *, episodes: int, seed: int) -> dict[str, float]:
    """Roll a CPU copy of ``policy`` out for ``episodes`` episodes (scene seeds ``seed ..``).

    The generation noise is a function of ``(seed, episode seed, call)`` (``EpisodeNoise``), so an
    evaluation never moves the training RNGs and every evaluation during a run meets the same
    scenes and noise. Returns ``{"success_rate", "episodes", "calls"}``.
    """
    if episodes < 1:
        raise ValueError(f"eval.episodes={episodes} is invalid: expected an int >= 1")
    actor = copy.deepcopy(policy).cpu().eval()
    records = evaluate_episodes(actor, env_cfg, task=env_cfg.name or env_cfg.task_id, policy_label="train",
                                episodes=episodes, seed=seed, noise_seed=seed)
    warn_clipped_actions(records, f"closed-loop evaluation on {env_cfg.name or env_cfg.task_id}")
    return {"success_rate": sum(r.success for r in records) / episodes, "episodes": float(episodes),
            "calls": float(sum(r.calls for r in records))}
