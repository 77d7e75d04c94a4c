"""Collect scripted-expert demonstrations into a demo store (resumable).

    python recipes/collect_demos.py env=ButtonSequence episodes=200 out_dir=demos/buttons
    python recipes/collect_demos.py 'envs=[ButtonSequence,ButtonCount]' episodes=100 out_dir=demos/memory
    python recipes/collect_demos.py env=SO101ButtonSequence episodes=200 out_dir=demos/so101 obs_mode=rgb
    python recipes/collect_demos.py env=PushCube env.max_episode_steps=80 out_dir=demos/push   # an env field

One stored frame per env step (the per-step env: ``make_env(cfg, per_step=True)``, no ChunkedActions), so
training can use windows of stride 1 or H. Rerunning the same command after an interruption
resumes: finished episodes are kept, a half-written one is discarded. An ``so101_sim`` env config
(SO101ButtonSequence) collects through SO101Env: ``proprio`` and ``action`` in LeRobot units [6],
those of the real arm. See docs/data.md.
"""

from __future__ import annotations

import dataclasses
import logging

import hydra
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from recast_rl.cli import recipe_help
from recast_rl.cli.sweep import check_sweep_output
from recast_rl.collection.demos import CollectStats, collect_demos
from recast_rl.core.threads import set_threads
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.config_groups import composed_env_configs, register_env_groups
from recast_rl.recipes.schemas import check_recipe_options

logger = logging.getLogger("collect_demos")
recipe_help.register()
register_env_groups()


def make_env_configs(cfg: DictConfig) -> list[EnvConfig]:
    """``env=A`` and/or ``envs=[B,C]`` composed (``obs_mode``, when set, for every env); the old ``env=[A,B]``
    still read."""
    configs = composed_env_configs(cfg, example="envs=[ButtonSequence,ButtonCount]", with_env=True)
    if cfg.obs_mode is None:
        return list(configs.values())
    return [EnvConfig.from_dict({**dataclasses.asdict(c), "obs_mode": cfg.obs_mode}) for c in configs.values()]


def make_progress(env_cfgs: list[EnvConfig], episodes: int):
    bars: dict[str, tqdm] = {}

    def progress(env: str, committed: int, target: int, stats: CollectStats) -> None:
        if env not in bars:
            bars[env] = tqdm(total=target, initial=committed - 1, desc=env, unit="demo")
        bar = bars[env]
        bar.update(1)
        bar.set_postfix(demos_s=f"{stats.demos_per_s:.2f}", success=f"{stats.successes}/{stats.attempts}")
        if committed >= target:
            bar.close()

    return progress


@hydra.main(config_path="configs", config_name="collect_demos", version_base=None)
def main(cfg: DictConfig) -> None:
    check_recipe_options(cfg, "collect_demos")  # every option's type and range, before anything is written
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    check_sweep_output(cfg, "out_dir")  # -m: one store per job
    set_threads(cfg.threads)
    env_cfgs = make_env_configs(cfg)
    results = collect_demos(
        cfg.out_dir,
        env_cfgs,
        cfg.episodes,
        chunk_size=cfg.chunk_size,
        keep_failures=cfg.keep_failures,
        seed=cfg.seed,
        max_attempts=cfg.max_attempts,
        pad_to=OmegaConf.to_container(cfg.pad_to, resolve=True),
        expert=cfg.expert,
        progress=make_progress(env_cfgs, cfg.episodes),
    )
    for r in results:
        logger.info(
            "%s: +%d episodes (%d frames), %d attempts, %.2f demos/s",
            r.env,
            r.committed,
            r.frames,
            r.attempts,
            r.demos_per_s,
        )


if __name__ == "__main__":
    main()
