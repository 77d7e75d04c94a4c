"""The SO-101 rollout recipe in tests: env-config variants, its config, a tiny checkpoint that fits."""

from __future__ import annotations

from pathlib import Path

import torch
import yaml
from omegaconf import open_dict

from tests.support.recipes import compose_recipe, load_recipe

ROOT = Path(__file__).resolve().parents[2]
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


def so101_env_overrides(fields: dict, **task_kwargs) -> list[str]:
    """``env=SO101ButtonSequence`` with ``fields`` replaced and ``task_kwargs`` added to its task's, the
    Hydra way (``env.FIELD=VALUE``)."""
    data = yaml.safe_load((ROOT / "envs" / "SO101ButtonSequence.yaml").read_text())
    fields = {**fields, "task_kwargs": {**data["task_kwargs"], **task_kwargs}}
    flow = {k: yaml.safe_dump(v, default_flow_style=True, width=10_000).strip().removesuffix("\n...")
            for k, v in fields.items()}
    return ["env=SO101ButtonSequence", *(f"env.{k}={v}" for k, v in flow.items())]


def rollout_config(tmp_path: Path, checkpoint: Path, env: str | dict, task_kwargs: dict | None = None, **overrides):
    """The recipe's config, composed as ``hydra.main`` does; ``env`` an env config name, or the fields of a
    SO101ButtonSequence variant (``env.FIELD=VALUE`` overrides, ``task_kwargs`` added to its task's)."""
    env_args = [f"env={env}"] if isinstance(env, str) else so101_env_overrides(env, **(task_kwargs or {}))
    cfg = compose_recipe("so101_rollout", [f"checkpoint={checkpoint}", f"out_dir={tmp_path / 'out'}", "trials=2",
                                           *env_args])
    with open_dict(cfg):
        cfg.merge_with(overrides)
    return cfg


def save_tiny_checkpoint(path: Path, env_fields: dict, encoder: dict | None = None) -> Path:
    """A tiny policy sized from the env config's SO101Env (the env factory), with the encoder ``encoder`` chooses
    (None: the small one), saved through recast_rl.checkpoint."""
    from recast_rl.checkpoint import save_checkpoint
    from recast_rl.envs.config import load_env_config
    from recast_rl.envs.factory import make_base_env
    from recast_rl.policy import RecastPolicy

    torch.manual_seed(0)
    with make_base_env(load_env_config(so101_env_yaml(path.parent / "env.yaml", env_fields))) as env:
        policy = RecastPolicy.from_env(env, "tiny", encoder=encoder)
    assert policy.config.expert.chunk_size == env_fields["chunk_size"]
    return save_checkpoint(path, policy=policy, ema_policy=policy, step=0)
