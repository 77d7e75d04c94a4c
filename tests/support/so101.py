"""The SO-101 rollout recipe in tests: env-config variants, its config, a tiny checkpoint that fits."""

from __future__ import annotations

from pathlib import Path

import torch
import yaml
from omegaconf import OmegaConf

from tests.support.recipes import load_recipe

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "recipes" / "configs" / "so101_rollout.yaml"
MAX_STEPS = 12  # env steps per trial: 3 policy calls of H=4 (tiny preset)
#: the shipped SO-101 demo config, resized for the tiny policy: H=4 (its task's hold too), state only, 12 steps
STATE_ONLY = {"obs_mode": "state", "chunk_size": 4, "max_episode_steps": MAX_STEPS, "camera_size": [32, 32]}
WRIST = {**STATE_ONLY, "obs_mode": "rgb+state"}  # the first camera frame costs ~17 s (renderer start, lavapipe)


def rollout_recipe():
    return load_recipe("so101_rollout")


def so101_env_yaml(path: Path, fields: dict, **task_kwargs) -> Path:
    """A variant of envs/SO101ButtonSequence.yaml with ``fields`` replaced (the factory passes its chunk_size
    to the task)."""
    data = yaml.safe_load((ROOT / "envs" / "SO101ButtonSequence.yaml").read_text())
    data.update(fields)
    data["task_kwargs"] = {**data["task_kwargs"], **task_kwargs}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return path


def rollout_config(tmp_path: Path, checkpoint: Path, env: Path | str | dict, **overrides):
    """The recipe's config; ``env`` a YAML path or name, or the fields of a SO101ButtonSequence variant."""
    if isinstance(env, dict):
        env = so101_env_yaml(tmp_path / "envs" / "SO101ButtonSequence-test.yaml", env)
    cfg = OmegaConf.load(CONFIG)
    cfg.merge_with({"checkpoint": str(checkpoint), "out_dir": str(tmp_path / "out"), "trials": 2, "env": str(env)})
    cfg.merge_with(overrides)
    return cfg


def save_tiny_checkpoint(path: Path, env_fields: dict) -> Path:
    """A tiny policy sized from the env config's SO101Env (the env factory), saved through recast_rl.checkpoint."""
    from recast_rl.checkpoint import save_checkpoint
    from recast_rl.envs.config import load_env_config
    from recast_rl.envs.factory import make_base_env
    from recast_rl.policy import RecastPolicy

    torch.manual_seed(0)
    with make_base_env(load_env_config(so101_env_yaml(path.parent / "env.yaml", env_fields))) as env:
        policy = RecastPolicy.from_env(env, "tiny")
    assert policy.config.expert.chunk_size == env_fields["chunk_size"]
    return save_checkpoint(path, policy=policy, ema_policy=policy, step=0)
