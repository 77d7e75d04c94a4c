"""Export demo-store episodes and rollouts as a LeRobot dataset (``LeRobotDataset`` v3.0).

Written with LeRobot's own ``LeRobotDataset.create`` + ``add_frame`` / ``save_episode`` /
``finalize`` (offline; videos encoded by LeRobot through PyAV), into a temporary sibling directory
that is renamed onto ``root`` only once the dataset is complete and LeRobot has read it back, so
``root`` holds a whole dataset or nothing.

Features are mapped by an explicit ``feature_map`` ``{LeRobot feature: store key}``; the default
(:func:`so101_export_map`) is the inverse of the import's SO-101 mapping. Images ``uint8 [3, H, W]``
become ``video`` features (``observation.images.<cam>``, shape ``(H, W, 3)``); other fields become
``float32`` features named after the SO-101 joints when their size is 6 or 12 (``shoulder_pan.pos``,
or ``left_``/``right_`` prefixed as ``BiSOFollower`` writes them). Values are written as they are:
the store must already hold LeRobot units.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key

from recast_rl import keys
from recast_rl.data.demo_store import DemoStore
from recast_rl.data.lerobot_import import ACTION_FEATURE, ENV_STATE_FEATURE, IMAGE_PREFIX, STATE_FEATURE
from recast_rl.data.schema import FieldSpec, builtin_fields, key_str

logger = logging.getLogger(__name__)

#: LeRobot's default encoder (AV1); "h264" and "hevc" are the other software choices.
DEFAULT_VCODEC = "libsvtav1"


@dataclass(frozen=True)
class LeRobotExportReport:
    root: Path
    episodes: int
    frames: int
    features: tuple[str, ...]


def so101_export_map(episode: TensorDictBase) -> dict[str, NestedKey]:
    """LeRobot feature -> store key: ``proprio`` -> state, ``action``, ``task_state`` (when recorded) ->
    ``observation.environment_state`` (LeRobot's feature for the environment's state), every camera -> a video."""
    mapping: dict[str, NestedKey] = {STATE_FEATURE: keys.PROPRIO, ACTION_FEATURE: keys.ACTION}
    if episode.get(keys.TASK_STATE, None) is not None:
        mapping[ENV_STATE_FEATURE] = keys.TASK_STATE
    images = episode.get(keys.IMAGES, None)
    if images is not None:
        for camera in sorted(images.keys()):
            mapping[IMAGE_PREFIX + camera] = keys.camera_key(camera)
    return mapping


def joint_feature_names(size: int) -> list[str]:
    """LeRobot's per-dim names of an SO-101 state/action vector of ``size`` 6 (one arm) or 12 (two)."""
    from recast_rl.envs.so101.joints import ACTION_SUFFIX, DUAL_ARM, JOINT_NAMES, SINGLE_ARM, arm_prefix

    arms = {len(JOINT_NAMES): SINGLE_ARM, 2 * len(JOINT_NAMES): DUAL_ARM}.get(size)
    if arms is None:
        return [f"dim_{i}" for i in range(size)]
    return [f"{arm_prefix(arm)}{joint}{ACTION_SUFFIX}" for arm in arms for joint in JOINT_NAMES]


def _features(episode: TensorDictBase, mapping: Mapping[str, NestedKey]) -> dict[str, dict]:
    features: dict[str, dict] = {}
    for name, key in mapping.items():
        value = episode.get(key, None)
        if value is None:
            raise KeyError(f"feature_map[{name!r}] = {key_str(key)!r}: the episode has no such field")
        if isinstance(key, tuple) and key[0] == keys.IMAGES:
            if value.dtype != torch.uint8 or value.ndim != 4 or value.shape[1] != 3:
                raise ValueError(
                    f"{key_str(key)}: expected uint8 RGB images [T, 3, H, W], got {value.dtype} {list(value.shape)}"
                )
            h, w = value.shape[-2:]
            features[name] = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
        else:
            if value.ndim != 2 or not value.dtype.is_floating_point:
                raise ValueError(
                    f"{key_str(key)}: expected a float vector per frame [T, D], got {value.dtype} {list(value.shape)}"
                )
            size = value.shape[-1]
            joints = key in (keys.PROPRIO, keys.ACTION)
            names = joint_feature_names(size) if joints else [f"dim_{i}" for i in range(size)]
            features[name] = {"dtype": "float32", "shape": (size,), "names": names}
    return features


def export_lerobot_dataset(
    episodes: DemoStore | Iterable[tuple[TensorDictBase, str]],
    root: str | os.PathLike,
    *,
    fps: int,
    repo_id: str | None = None,
    feature_map: Mapping[str, NestedKey] | None = None,
    robot_type: str = "so101_follower",
    vcodec: str = DEFAULT_VCODEC,
) -> LeRobotExportReport:
    """Write episodes as a new LeRobot dataset at ``root`` (which must not exist).

    Args:
        episodes: a :class:`DemoStore` (every committed episode, with its instruction as the task
            text), or ``(episode [T], instruction)`` pairs, each episode holding per-step fields
            (``action [T, d_a]``, observations) as a store frame does.
        fps: frames per second of the recording (the env's control rate).
        repo_id: the dataset's name for LeRobot; defaults to ``local/<root dir name>``.
        feature_map: LeRobot feature -> store key; default :func:`so101_export_map` of the first
            episode. Every episode must hold every mapped field with the same shape.
        robot_type: ``info.json``'s ``robot_type`` (``so101_follower``, ``bi_so_follower``, ...).
        vcodec: the video encoder (LeRobot's choices: ``libsvtav1``, ``h264``, ``hevc``).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if root.exists():
        raise FileExistsError(f"cannot export a LeRobot dataset to {root}: it exists")
    if not isinstance(fps, int) or fps <= 0:
        raise ValueError(f"fps={fps!r}; expected a positive int (LeRobot stores an integer frame rate)")
    repo_id = repo_id or f"local/{root.name}"
    if isinstance(episodes, DemoStore):
        store = episodes
        episodes = ((store.episode(i), store.instructions[e.instruction_id]) for i, e in enumerate(store.episodes()))
    tmp = root.with_name(f".{root.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    dataset = None
    mapping: dict[str, NestedKey] | None = None
    count = frames = 0
    try:
        for episode, instruction in episodes:
            if mapping is None:
                mapping = {k: unravel_key(v) for k, v in (feature_map or so101_export_map(episode)).items()}
                features = _features(episode, mapping)
                _warn_unexported(episode, mapping)
                dataset = LeRobotDataset.create(
                    repo_id,
                    fps,
                    features,
                    root=tmp,
                    robot_type=robot_type,
                    use_videos=True,
                    vcodec=vcodec,
                    video_backend="pyav",  # decoding is ours (lerobot_import); silences the torchcodec probe
                )
            _add_episode(dataset, episode, instruction, mapping, features, count)
            count += 1
            frames += episode.batch_size[0]
        if dataset is None:
            raise ValueError("no episodes to export")
        dataset.finalize()
        check = LeRobotDataset(repo_id, root=tmp, download_videos=False, video_backend="pyav")  # LeRobot reads it back
        if (check.meta.total_episodes, check.meta.total_frames) != (count, frames):
            raise RuntimeError(
                f"{tmp}: LeRobot reads {check.meta.total_episodes} episodes / {check.meta.total_frames} frames, "
                f"wrote {count} / {frames}"
            )
        os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    logger.info("exported %d episodes (%d frames) to LeRobot dataset %s", count, frames, root)
    return LeRobotExportReport(root, count, frames, tuple(mapping))


#: per-frame fields a store computes itself (the chunks, the bookkeeping); never a recorded observation
_COMPUTED = {key_str(f.key) for f in builtin_fields(1, FieldSpec(keys.ACTION, (1,), torch.float32))}


def _warn_unexported(episode: TensorDictBase, mapping: Mapping[str, NestedKey]) -> None:
    """Log a warning naming the episode's recorded fields that no LeRobot feature takes (the feature map leaves
    them out; the store's computed fields and the instruction, LeRobot's task, are not counted)."""
    mapped = {key_str(k) for k in mapping.values()}
    recorded = {key_str(k) for k in episode.keys(True, True)} - _COMPUTED - {key_str(keys.INSTRUCTION)}
    left = sorted(recorded - mapped)
    if left:
        logger.warning("export_lerobot_dataset: fields %s are not exported (feature_map %s maps %s); map each to a "
                       "LeRobot feature in feature_map to keep it", left, "given" if mapping else "default",
                       sorted(mapped))


def _add_episode(
    dataset,
    episode: TensorDictBase,
    instruction: str,
    mapping: Mapping[str, NestedKey],
    features: Mapping[str, dict],
    index: int,
) -> None:
    if episode.batch_dims != 1:
        raise ValueError(f"episode {index}: expected a TensorDict [T], got batch_size {list(episode.batch_size)}")
    if not isinstance(instruction, str) or not instruction:
        raise ValueError(f"episode {index}: instruction must be a non-empty str (LeRobot's task), got {instruction!r}")
    columns: dict[str, np.ndarray] = {}
    for name, key in mapping.items():
        value = episode.get(key, None)
        if value is None:
            raise KeyError(f"episode {index}: no field {key_str(key)!r} (mapped to {name!r})")
        if features[name]["dtype"] == "video":
            array = value.permute(0, 2, 3, 1).contiguous().numpy()  # [T, H, W, 3]
            expected = features[name]["shape"]
        else:
            array = value.to(torch.float32).numpy()  # [T, D]
            expected = features[name]["shape"]
        if tuple(array.shape[1:]) != tuple(expected):
            raise ValueError(
                f"episode {index}: field {key_str(key)!r} has per-frame shape {list(array.shape[1:])}, "
                f"the dataset's {name!r} has {list(expected)}"
            )
        if features[name]["dtype"] != "video" and not np.isfinite(array).all():
            raise ValueError(f"episode {index}: field {key_str(key)!r} holds non-finite values")
        columns[name] = array
    for t in range(episode.batch_size[0]):
        dataset.add_frame({**{name: col[t] for name, col in columns.items()}, "task": instruction})
    dataset.save_episode()
