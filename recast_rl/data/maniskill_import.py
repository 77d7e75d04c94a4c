"""Import ManiSkill's own trajectory files (``.h5`` + ``.json``, as written by ``RecordEpisode``).

Format (``mani_skill/utils/wrappers/record.py``): the JSON holds ``env_info`` (``env_id``,
``env_kwargs``) and ``episodes`` (``episode_id``, ``episode_seed``, ``elapsed_steps``, ``success``,
...); the h5 holds one group ``traj_<episode_id>`` per episode with ``actions [T, d_a]``,
``terminated``/``truncated``/``success [T]`` and, when recorded with observations, ``obs``: a nested
group (or, for ``obs_mode="state"``, one array) of ``[T + 1, ...]`` observations. The last
observation (after the last action) is dropped: frame t pairs ``obs[t]`` with ``actions[t]``.

Observations are mapped onto the store's keys by an explicit ``obs_map``: ``{store key: [source,
...]}`` where a source is a path under ``obs`` (``"agent/qpos"``), optionally slicing the last dim
(``"agent/qpos[0:7]"``, or ``"[0:9]"`` for a flat ``obs`` array); several sources are
concatenated along the last dim. A source whose leaf is named ``rgb`` (``[T+1, H, W, C]``) becomes
a ``uint8 [T, C, H, W]`` image. Nothing is mapped implicitly.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey, unravel_key

from recast_rl import keys
from recast_rl.data.demo_store import DemoStore
from recast_rl.data.schema import key_str, schema_from_episode

logger = logging.getLogger(__name__)

_SOURCE = re.compile(r"^(?P<path>[^\[\]]*)(\[(?P<lo>-?\d*):(?P<hi>-?\d*)\])?$")


@dataclass(frozen=True)
class ImportReport:
    imported: int
    skipped_failures: int
    frames: int


def _read_source(traj: h5py.Group, source: str, where: str) -> np.ndarray:
    match = _SOURCE.match(source)
    if match is None:
        raise ValueError(f"obs_map source {source!r}: expected 'path/in/obs' or 'path[lo:hi]'")
    if "obs" not in traj:
        raise KeyError(
            f"{where}: no 'obs' in the trajectory; record it with an obs_mode other than 'none' "
            "(or replay it with mani_skill.trajectory.replay_trajectory to add observations)"
        )
    node: h5py.Group | h5py.Dataset = traj["obs"]
    for part in filter(None, match["path"].split("/")):
        if not isinstance(node, h5py.Group) or part not in node:
            have = list(node.keys()) if isinstance(node, h5py.Group) else "a dataset"
            raise KeyError(f"{where}: obs source {source!r}: no {part!r} (found {have})")
        node = node[part]
    if not isinstance(node, h5py.Dataset):
        raise KeyError(f"{where}: obs source {source!r} is a group with {list(node.keys())}; name a dataset")
    data = node[()]
    lo, hi = match["lo"], match["hi"]
    if match.group(2):
        data = data[..., int(lo) if lo else None : int(hi) if hi else None]
    if node.name.rsplit("/", 1)[-1] == "rgb":
        if data.ndim != 4:
            raise ValueError(f"{where}: rgb source {source!r} has shape {data.shape}, expected [T+1, H, W, C]")
        data = np.ascontiguousarray(data.transpose(0, 3, 1, 2))  # [T+1, C, H, W]
    elif data.ndim == 1:
        data = data[:, None]
    return data


def _episode_td(traj: h5py.Group, obs_map: Mapping[NestedKey, Sequence[str]], where: str) -> TensorDict:
    actions = torch.as_tensor(traj["actions"][()])  # [T, d_a]
    if actions.ndim != 2:
        raise ValueError(
            f"{where}: actions has shape {tuple(actions.shape)}, expected [T, d_a] (dict actions are not supported)"
        )
    length = actions.shape[0]
    td = TensorDict({keys.ACTION: actions}, batch_size=[length])
    for key, sources in obs_map.items():
        if isinstance(sources, str):
            sources = [sources]
        parts = [_read_source(traj, s, where) for s in sources]
        for s, p in zip(sources, parts, strict=True):
            if p.shape[0] != length + 1:
                raise ValueError(f"{where}: obs source {s!r} has {p.shape[0]} steps, expected T+1={length + 1}")
        value = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=-1)
        td.set(unravel_key(key), torch.as_tensor(value[:length]))  # drop the final observation
    return td


def import_maniskill_trajectories(
    h5_path: str | os.PathLike,
    store: DemoStore | str | os.PathLike,
    *,
    obs_map: Mapping[NestedKey, Sequence[str] | str],
    instruction: str,
    chunk_size: int | None = None,
    task: str | None = None,
    json_path: str | os.PathLike | None = None,
    success_only: bool = True,
    max_episodes: int | None = None,
) -> ImportReport:
    """Append the episodes of a ManiSkill trajectory file to a demo store.

    Args:
        h5_path: the ``.h5`` file; its ``.json`` sits next to it unless ``json_path`` says otherwise.
        store: an open writable :class:`DemoStore`, or a path: an existing store is opened (its H
            and schema must match), a new one is created with ``chunk_size`` and the schema of the
            first imported episode.
        obs_map: store key -> observation sources (see the module docstring).
        instruction: the instruction text of every imported episode (ManiSkill files carry none).
        task: task name in the store; defaults to the file's ``env_info.env_id``.
        success_only: skip episodes whose JSON ``success`` (or last h5 ``success``) is False.
        max_episodes: import at most this many episodes.
    """
    h5_path = Path(h5_path)
    json_path = Path(json_path) if json_path is not None else h5_path.with_suffix(".json")
    meta = json.loads(json_path.read_text())
    for name in ("env_info", "episodes"):
        if name not in meta:
            raise KeyError(f"{json_path}: missing {name!r}; is this a ManiSkill trajectory JSON?")
    env_info = meta["env_info"] or {}
    task = task or env_info.get("env_id")
    if not task:
        raise ValueError(f"{json_path}: env_info has no env_id; pass task=")
    task_info = {
        "source": "maniskill_h5",
        "env_id": env_info.get("env_id"),
        "env_kwargs": env_info.get("env_kwargs", {}),
    }
    if isinstance(store, DemoStore) and chunk_size is not None and chunk_size != store.chunk_size:
        raise ValueError(f"chunk_size={chunk_size} but the given store holds H={store.chunk_size}")
    own_store = not isinstance(store, DemoStore)
    opened: DemoStore | None = store if isinstance(store, DemoStore) else None
    imported = skipped = frames = 0
    try:
        with h5py.File(h5_path, "r") as f:
            for ep in meta["episodes"]:
                if max_episodes is not None and imported >= max_episodes:
                    break
                name = f"traj_{ep['episode_id']}"
                where = f"{h5_path}:{name}"
                if name not in f:
                    raise KeyError(f"{where}: listed in {json_path.name} but absent from the h5 file")
                traj = f[name]
                success = ep.get("success")
                if success is None and "success" in traj:
                    success = bool(traj["success"][-1])
                if success is None and success_only:
                    raise ValueError(f"{where}: no success flag in the JSON or h5; pass success_only=False")
                if success_only and not success:
                    skipped += 1
                    continue
                td = _episode_td(traj, obs_map, where)
                if opened is None:
                    opened = DemoStore.open_or_create(store, chunk_size, schema_from_episode(td))
                opened.add_episode(
                    td,
                    task=task,
                    instruction=instruction,
                    success=bool(success),
                    seed=ep.get("episode_seed"),
                    task_info=task_info,
                )
                imported += 1
                frames += td.batch_size[0]
    finally:
        if own_store and opened is not None:
            opened.close()
    logger.info(
        "imported %d episodes (%d frames) from %s into %s; skipped %d failures; keys %s",
        imported,
        frames,
        h5_path,
        getattr(opened, "path", store),
        skipped,
        [key_str(k) for k in obs_map],
    )
    return ImportReport(imported, skipped, frames)
