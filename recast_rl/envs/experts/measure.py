"""Measure an expert's success rate and speed on the raw ManiSkill env.

    python -m recast_rl.envs.experts.measure ButtonSequence-v1 --episodes 100 --kwargs '{"sequence": "T1"}'

Episode limits default to the project's env configs (``envs/*.yaml``) for the task.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

import recast_rl.envs.tasks  # noqa: F401  (registers the memory tasks; configures Vulkan)
from recast_rl.envs.config import load_env_config
from recast_rl.envs.experts import make_expert

logger = logging.getLogger(__name__)

#: the env config (``envs/<name>.yaml``) whose episode limit a task is measured under
DEFAULT_CONFIGS: dict[str, str] = {
    "ButtonSequence-v1": "ButtonSequence",
    "ButtonCount-v1": "ButtonCount",
    "RememberColor-v1": "RememberColor",
    "PushCube-v1": "PushCube",
    "PickCube-v1": "PickCube",
    "StackCube-v1": "StackCube",
    "SO101ButtonSequence-v1": "SO101ButtonSequence",
}


@dataclass(frozen=True)
class ExpertReport:
    task_id: str
    episodes: int
    successes: int
    mean_steps: float
    max_steps: int
    seconds_per_episode: float
    steps_per_second: float
    failed_seeds: tuple[int, ...]

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes


def measure_expert(
    task_id: str, episodes: int, first_seed: int = 0, max_episode_steps: int | None = None, *,
    expert: Any | None = None, **task_kwargs: Any
) -> ExpertReport:
    """Run ``expert`` (default ``make_expert(task_id)``) for seeds ``first_seed .. first_seed + episodes - 1``
    (state obs, CPU sim)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    cfg = load_env_config(DEFAULT_CONFIGS[task_id]) if task_id in DEFAULT_CONFIGS else None
    if max_episode_steps is None:
        if cfg is None:
            raise KeyError(
                f"no default env config for {task_id!r}; pass max_episode_steps (known: {sorted(DEFAULT_CONFIGS)})"
            )
        max_episode_steps = cfg.max_episode_steps
    # the experts' controller: pd_ee_delta_pos, or the config's (SO-101 tasks: pd_joint_pos)
    control_mode = cfg.control_mode if cfg is not None else "pd_ee_delta_pos"
    env = gym.make(
        task_id, obs_mode="state", control_mode=control_mode, max_episode_steps=max_episode_steps, **task_kwargs
    )
    expert = make_expert(task_id) if expert is None else expert
    lengths, failed = [], []
    start = time.perf_counter()
    try:
        for seed in range(first_seed, first_seed + episodes):
            env.reset(seed=seed)
            expert.reset(env, seed=seed)
            steps, done = 0, False
            while not done:  # the TimeLimit wrapper truncates at max_episode_steps
                _, _, terminated, truncated, info = env.step(expert.act(env))
                steps += 1
                done = bool(terminated.any() or truncated.any())
            lengths.append(steps)
            if not bool(info["success"].all()):
                failed.append(seed)
    finally:
        env.close()
    seconds = time.perf_counter() - start
    return ExpertReport(
        task_id=task_id,
        episodes=episodes,
        successes=episodes - len(failed),
        mean_steps=sum(lengths) / episodes,
        max_steps=max(lengths),
        seconds_per_episode=seconds / episodes,
        steps_per_second=sum(lengths) / seconds,
        failed_seeds=tuple(failed),
    )


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("task_id")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--max-episode-steps", type=int, default=None)
    parser.add_argument("--kwargs", default="{}", help="task constructor kwargs as JSON")
    args = parser.parse_args()
    r = measure_expert(args.task_id, args.episodes, args.first_seed, args.max_episode_steps, **json.loads(args.kwargs))
    logger.info(
        "%s %s: success %d/%d = %.2f, steps mean %.1f max %d, %.3f s/episode, %.0f steps/s, failed seeds %s",
        r.task_id, args.kwargs, r.successes, r.episodes, r.success_rate, r.mean_steps, r.max_steps,
        r.seconds_per_episode, r.steps_per_second, list(r.failed_seeds),
    )


if __name__ == "__main__":
    main()
