"""Write rollouts to mp4 (one frame per policy call: the frames the policy saw)."""

from __future__ import annotations

import logging
from pathlib import Path

import imageio.v2 as imageio
import torch
from tensordict import TensorDictBase

from recast_rl import keys

logger = logging.getLogger(__name__)


def write_mp4(frames: torch.Tensor, path: str | Path, fps: int = 10) -> Path:
    """Write uint8 frames ``[T, C, H, W]`` (C = 3) to an mp4 file; returns the path."""
    if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[1] != 3:
        raise ValueError(f"frames: got {frames.dtype} {tuple(frames.shape)}; expected uint8 [T, 3, H, W]")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    array = frames.permute(0, 2, 3, 1).cpu().numpy()  # [T, H, W, C]
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1) as writer:
        for frame in array:
            writer.append_data(frame)
    logger.info("wrote %d frames to %s", len(array), path)
    return path


def rollout_frames(rollout: TensorDictBase, camera: str) -> torch.Tensor:
    """Frames of a single-env rollout ``[T, ...]``: the first observation then every next one, ``[T + 1, 3, H, W]``."""
    key = keys.camera_key(camera)
    if rollout.ndim != 1:
        raise ValueError(f"rollout batch {tuple(rollout.batch_size)}; expected one env's rollout [T] (index it first)")
    return torch.cat([rollout.get(key)[:1], rollout.get(("next", *key))], dim=0)


def write_rollout_mp4(rollout: TensorDictBase, camera: str, path: str | Path, fps: int = 10) -> Path:
    """Write the camera frames of a single-env rollout to mp4."""
    return write_mp4(rollout_frames(rollout, camera), path, fps=fps)
