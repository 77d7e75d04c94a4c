"""Import LeRobot datasets (``LeRobotDataset`` v3.0 or v2.1 on disk) into a demo store.

A v3.0 dataset directory (LeRobot 0.4.x) holds ``meta/info.json`` (features, fps, codebase
version), ``meta/tasks.parquet`` (task texts), ``meta/episodes/*/*.parquet`` (per-episode rows and
video spans), ``data/*/*.parquet`` (one row per frame: ``observation.state``, ``action``,
``episode_index``, ``frame_index``, ``timestamp``, ``task_index``, ...) and
``videos/<feature>/*/*.mp4`` (the camera frames; several episodes back to back in one file).
It is opened with LeRobot's own ``LeRobotDataset(repo_id, root=...)``, which reads a local root
offline. A v2.1 directory (earlier LeRobot releases: ``meta/episodes.jsonl``, ``meta/tasks.jsonl``,
one ``data/chunk-*/episode_*.parquet`` and one ``videos/chunk-*/<feature>/episode_*.mp4`` per
episode) is read with pyarrow: LeRobot 0.4.4 only converts v2.1, with a script that needs the
``jsonlines`` package (not installed here) and rewrites the dataset in place (docs/data.md).

LeRobot's frame access (``dataset[i]``) cannot decode videos here (its ``pyav`` backend calls
``torchvision.io.VideoReader``, gone from torchvision 0.29, and torchcodec is not installed), so
the frames are decoded with PyAV directly, at the timestamps LeRobot itself would query (the
episode's start in the file, ``from_timestamp`` in v3.0 and 0 in v2.1, + the frame's
``timestamp``, within ``tolerance_s``). TorchRL's ``LeRobotExperienceReplay`` is not used: it
reads datasets only from a Hub snapshot (``snapshot_download``), not from a local root, and
decodes videos only with torchcodec (``docs/so101.md``, "Data").

Features are mapped onto the store's keys by an explicit ``feature_map`` ``{store key: LeRobot
feature}``; :func:`so101_feature_map` is the SO-101 one (``observation.state`` -> ``proprio``,
``action`` -> ``action``, ``observation.images.<cam>`` -> ``images/<cam>``). Values keep LeRobot's
units (SO-101: joints in degrees, the gripper in 0-100). Each episode's task text becomes its
instruction; chunks are computed by the store.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey, unravel_key

from recast_rl import keys
from recast_rl.data.demo_store import METADATA, DemoStore
from recast_rl.data.schema import key_str, schema_from_episode

logger = logging.getLogger(__name__)

#: On-disk format versions this importer reads: LeRobot 0.4.x writes v3.0, earlier releases v2.1.
SUPPORTED_VERSIONS = ("v3.0", "v2.1")
STATE_FEATURE = "observation.state"
#: LeRobot's feature for the environment's state (the store's ``task_state``)
ENV_STATE_FEATURE = "observation.environment_state"
ACTION_FEATURE = "action"
IMAGE_PREFIX = "observation.images."
_VISUAL_DTYPES = ("video", "image")


class LeRobotFormatError(ValueError):
    """The directory is not a LeRobot dataset this code can read, or does not match the mapping."""


@dataclass(frozen=True)
class LeRobotImportReport:
    imported: int
    frames: int
    instructions: tuple[str, ...]


def read_info(root: str | os.PathLike) -> dict:
    """``meta/info.json`` of a LeRobot dataset, with its version checked."""
    root = Path(root).expanduser()
    file = root / "meta" / "info.json"
    if not file.is_file():
        raise LeRobotFormatError(f"{file} does not exist: {root} is not a LeRobot dataset root")
    try:
        info = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LeRobotFormatError(f"{file} is not valid JSON ({e}): expected LeRobot's info.json object "
                                 "(truncated or damaged?)") from e
    if not isinstance(info, dict):
        raise LeRobotFormatError(f"{file} holds a JSON {type(info).__name__}; expected an object with "
                                 "codebase_version, fps and features (LeRobot's info.json)")
    version = info.get("codebase_version")
    if version not in SUPPORTED_VERSIONS:
        raise LeRobotFormatError(
            f"{file}: codebase_version is {version!r}, this importer reads {list(SUPPORTED_VERSIONS)}; "
            "convert it with a LeRobot release that writes v3.0"
        )
    features = info.get("features")
    if not isinstance(features, dict) or not features:
        raise LeRobotFormatError(
            f"{file}: features={features!r} is invalid: expected a non-empty object {{feature name: {{dtype, shape, "
            "...}}}} (LeRobot's info.json lists every recorded feature there)"
        )
    bad = sorted(name for name, feature in features.items() if not isinstance(feature, dict) or "dtype" not in feature)
    if bad:
        raise LeRobotFormatError(f"{file}: features {bad} are invalid: expected an object with a 'dtype' each, got "
                                 f"{[features[n] for n in bad][:3]!r}")
    return info


def so101_feature_map(info: Mapping) -> dict[NestedKey, str]:
    """The SO-101 mapping: state -> proprio, action -> action, ``observation.environment_state`` (when the
    dataset has it) -> task_state, every camera -> ``images/<cam>``."""
    features = info["features"]
    mapping: dict[NestedKey, str] = {keys.PROPRIO: STATE_FEATURE, keys.ACTION: ACTION_FEATURE}
    if ENV_STATE_FEATURE in features:
        mapping[keys.TASK_STATE] = ENV_STATE_FEATURE
    for name, feature in features.items():
        if name.startswith(IMAGE_PREFIX) and feature.get("dtype") in _VISUAL_DTYPES:
            mapping[keys.camera_key(name[len(IMAGE_PREFIX) :])] = name
    return mapping


def _check_feature_map(feature_map: Mapping[NestedKey, str], features: Mapping, root: Path) -> dict:
    mapping = {unravel_key(k): v for k, v in feature_map.items()}
    if keys.ACTION not in mapping:
        raise LeRobotFormatError(f"feature_map needs an {keys.ACTION!r} entry; got keys {list(map(key_str, mapping))}")
    for key, name in mapping.items():
        if name not in features:
            raise LeRobotFormatError(
                f"feature_map[{key_str(key)!r}] = {name!r}: no such feature in {root}; features: {sorted(features)}"
            )
        visual = features[name].get("dtype") in _VISUAL_DTYPES
        is_image_key = isinstance(key, tuple) and key[0] == keys.IMAGES
        if visual != is_image_key:
            raise LeRobotFormatError(
                f"feature_map[{key_str(key)!r}] = {name!r}: a {features[name].get('dtype')} feature must map to "
                f"{'an image key' if visual else 'a key outside'} {keys.IMAGES}/<camera>"
            )
    return mapping


def _decode_span(path: Path, timestamps: np.ndarray, tolerance_s: float, where: str) -> np.ndarray:
    """The frames of ``path`` at ``timestamps`` (seconds) as uint8 ``[T, H, W, 3]``.

    Seeks to the key frame before the first timestamp and decodes up to the last one; each query
    takes the decoded frame nearest in time, which must lie within ``tolerance_s``.
    """
    import av  # PyAV: LeRobot's video dependency

    if not path.is_file():
        raise FileNotFoundError(f"{where}: video file {path} is missing")
    first, last = float(timestamps.min()), float(timestamps.max())
    times: list[float] = []
    frames: list[np.ndarray] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        time_base = Fraction(stream.time_base)
        container.seek(int(first / time_base), stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            t = float(frame.pts * time_base)
            if t < first - tolerance_s:
                continue
            times.append(t)
            frames.append(frame.to_ndarray(format="rgb24"))  # [H, W, 3]
            if t >= last - tolerance_s:
                break
    if not frames:
        raise LeRobotFormatError(f"{where}: {path} holds no frame at or after t={first:.4f}s")
    decoded = np.asarray(times)  # [F]
    nearest = np.abs(decoded[None, :] - timestamps[:, None]).argmin(1)  # [T]
    error = np.abs(decoded[nearest] - timestamps)
    if (error > tolerance_s).any():
        bad = int(error.argmax())
        raise LeRobotFormatError(
            f"{where}: no video frame within tolerance_s={tolerance_s} of t={timestamps[bad]:.4f}s in {path} "
            f"(nearest decoded frame at {decoded[nearest[bad]]:.4f}s); the video and the data table disagree"
        )
    return np.stack(frames)[nearest]


def _png_frames(column) -> np.ndarray:
    """An ``image`` feature's frames (PNG bytes in a parquet struct column) as uint8 ``[T, H, W, 3]``."""
    from PIL import Image

    data = column.combine_chunks().field("bytes")
    return np.stack([np.asarray(Image.open(io.BytesIO(b.as_py())).convert("RGB")) for b in data])


@dataclass(frozen=True)
class _EpisodeSource:
    """One episode's data as the importer needs it, whichever format version holds it."""

    columns: dict[str, np.ndarray]  # feature -> [T, ...] numeric values (+ timestamp, task_index)
    videos: dict[str, tuple[Path, float]]  # video feature -> (file, the episode's start in it, seconds)
    images: dict[str, np.ndarray]  # image feature -> uint8 [T, H, W, 3]


class _V30Reader:
    """v3.0 through LeRobot's own ``LeRobotDataset`` (a local root, offline)."""

    def __init__(self, root: Path, repo_id: str, info: dict, names: Sequence[str]) -> None:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        if not any((root / "data").rglob("*.parquet")):
            # LeRobotDataset would try to download the missing files from the Hub
            raise LeRobotFormatError(f"{root / 'data'} holds no parquet files: the dataset's frame table is missing")
        self.root = root
        self.dataset = LeRobotDataset(repo_id, root=root, download_videos=False, video_backend="pyav")
        meta = self.dataset.meta
        self.num_episodes = meta.total_episodes
        self.fps, self.robot_type, self.tolerance_s = meta.fps, meta.robot_type, self.dataset.tolerance_s
        self.task_texts = {int(i): str(t) for t, i in zip(meta.tasks.index, meta.tasks["task_index"], strict=True)}
        numeric = [n for n in names if info["features"][n]["dtype"] not in _VISUAL_DTYPES]
        table = self.dataset.hf_dataset.with_format("numpy")
        self.columns = {n: np.asarray(table[n]) for n in {*numeric, "timestamp", "task_index"}}  # [N, ...]
        absolute = np.asarray(table["index"])  # [N] global frame index of each table row
        self.row_of = np.full(int(absolute.max()) + 1, -1, dtype=np.int64)
        self.row_of[absolute] = np.arange(absolute.shape[0])
        self.names = list(names)

    def episode(self, e: int, where: str) -> _EpisodeSource:
        meta = self.dataset.meta
        ep = meta.episodes[e]
        if int(ep["episode_index"]) != e:
            raise LeRobotFormatError(f"{where}: row {e} of meta/episodes holds episode {ep['episode_index']}")
        rows = self.row_of[np.arange(int(ep["dataset_from_index"]), int(ep["dataset_to_index"]))]  # [T]
        if (rows < 0).any():
            raise LeRobotFormatError(f"{where}: frame rows missing from the data table")
        kinds = {n: meta.features[n]["dtype"] for n in self.names}
        videos = {
            n: (self.root / meta.get_video_file_path(e, n), float(ep[f"videos/{n}/from_timestamp"]))
            for n, kind in kinds.items()
            if kind == "video"
        }
        table = self.dataset.hf_dataset.data.table
        images = {n: _png_frames(table.column(n).take(rows)) for n, kind in kinds.items() if kind == "image"}
        return _EpisodeSource({n: v[rows] for n, v in self.columns.items()}, videos, images)


class _V21Reader:
    """v2.1 (LeRobot < 0.4: one parquet and one mp4 per episode, ``meta/*.jsonl``) read with pyarrow:
    LeRobot 0.4.4 itself only converts it (``convert_dataset_v21_to_v30``, which needs jsonlines)."""

    def __init__(self, root: Path, repo_id: str, info: dict, names: Sequence[str]) -> None:
        self.root, self.info, self.names = root, info, list(names)
        self.fps, self.robot_type = info["fps"], info.get("robot_type")
        self.tolerance_s = 1e-4  # LeRobotDataset's default
        episodes = _jsonl(root / "meta" / "episodes.jsonl")
        self.lengths = {int(r["episode_index"]): int(r["length"]) for r in episodes}
        self.num_episodes = len(self.lengths)
        if sorted(self.lengths) != list(range(self.num_episodes)):
            raise LeRobotFormatError(
                f"{root}/meta/episodes.jsonl: episode indices {sorted(self.lengths)[:8]}... "
                f"are not 0..{self.num_episodes - 1}"
            )
        self.task_texts = {int(r["task_index"]): str(r["task"]) for r in _jsonl(root / "meta" / "tasks.jsonl")}

    def _path(self, template_key: str, e: int, **extra: str) -> Path:
        chunk = e // int(self.info.get("chunks_size", 1000))
        return self.root / self.info[template_key].format(episode_chunk=chunk, episode_index=e, **extra)

    def episode(self, e: int, where: str) -> _EpisodeSource:
        import pyarrow.parquet as pq

        file = self._path("data_path", e)
        if not file.is_file():
            raise FileNotFoundError(f"{where}: data file {file} is missing")
        table = pq.read_table(file)
        if table.num_rows != self.lengths[e]:
            raise LeRobotFormatError(
                f"{where}: {file} holds {table.num_rows} rows, episodes.jsonl says {self.lengths[e]}"
            )
        kinds = {n: self.info["features"][n]["dtype"] for n in self.names}
        numeric = {*(n for n, k in kinds.items() if k not in _VISUAL_DTYPES), "timestamp", "task_index"}
        columns = {n: _numeric(table.column(n)) for n in numeric}
        videos = {n: (self._path("video_path", e, video_key=n), 0.0) for n, k in kinds.items() if k == "video"}
        images = {n: _png_frames(table.column(n)) for n, k in kinds.items() if k == "image"}
        return _EpisodeSource(columns, videos, images)


def _require_columns(root: Path, names: Sequence[str], mapping: Mapping[NestedKey, str]) -> None:
    """Every data parquet of the dataset holds a column per mapped non-video feature (and ``timestamp``,
    ``task_index``): a feature ``info.json`` lists but a file lacks would otherwise be read as empty values.
    Reads the files' schemas only."""
    import pyarrow.parquet as pq

    wanted = [*names, "timestamp", "task_index"]
    read_as = {name: key_str(key) for key, name in mapping.items()}
    for file in sorted((root / "data").rglob("*.parquet")):
        missing = [n for n in wanted if n not in pq.read_schema(file).names]
        if missing:
            uses = ", ".join(f"{n!r} (read as {read_as[n]})" if n in read_as else repr(n) for n in missing)
            raise LeRobotFormatError(f"{file}: the data table has no column {uses}; expected every data parquet to "
                                     f"hold the columns {wanted} (info.json lists these features; the file is "
                                     "incomplete, or pass a feature_map without them)")


def _numeric(column) -> np.ndarray:
    """A numeric parquet column ``[T]`` or ``[T, D]`` (list-typed per row) as a numpy array."""
    import pyarrow as pa

    kind = column.type
    if pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind) or pa.types.is_large_list(kind):
        return np.asarray(column.to_pylist(), dtype=kind.value_type.to_pandas_dtype())
    return column.to_numpy()


def _jsonl(file: Path) -> list[dict]:
    if not file.is_file():
        raise LeRobotFormatError(f"{file} does not exist: the dataset's metadata is incomplete")
    return [json.loads(line) for line in file.read_text().splitlines() if line.strip()]


def _images(frames_hwc: np.ndarray, image_size: tuple[int, int] | None, where: str) -> torch.Tensor:
    images = torch.from_numpy(np.ascontiguousarray(frames_hwc)).permute(0, 3, 1, 2).contiguous()  # [T, 3, H, W]
    if image_size is not None and tuple(images.shape[-2:]) != tuple(image_size):
        from torchvision.transforms.v2 import functional as TF

        images = TF.resize(images, list(image_size), antialias=True)  # uint8 in, uint8 out
    if images.shape[1] != 3:
        raise LeRobotFormatError(f"{where}: expected RGB frames [T, 3, H, W], got {list(images.shape)}")
    return images


def dataset_root(root: str | os.PathLike | None, repo_id: str | None) -> Path:
    """``root`` with ``~`` expanded; ``None``: LeRobot's own location of ``repo_id``,
    ``lerobot.utils.constants.HF_LEROBOT_HOME / repo_id`` (``$HF_LEROBOT_HOME``, by default
    ``~/.cache/huggingface/lerobot``), where ``LeRobotDataset(repo_id)`` keeps it."""
    if root is not None:
        return Path(root).expanduser()
    if repo_id is None:
        raise ValueError("root=None needs repo_id (the dataset is then read from LeRobot's HF_LEROBOT_HOME / repo_id); "
                         "pass root= the dataset directory or repo_id=")
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME).expanduser() / repo_id


def import_lerobot_dataset(
    root: str | os.PathLike | None,
    store: DemoStore | str | os.PathLike,
    *,
    feature_map: Mapping[NestedKey, str] | None = None,
    chunk_size: int | None = None,
    repo_id: str | None = None,
    task: str | None = None,
    episodes: Sequence[int] | None = None,
    image_size: tuple[int, int] | None = None,
    success: bool = True,
) -> LeRobotImportReport:
    """Append the episodes of a local LeRobot dataset to a demo store.

    Args:
        root: the dataset directory (the one holding ``meta/info.json``; ``~`` is expanded); read
            offline. ``None``: LeRobot's own copy of ``repo_id`` (:func:`dataset_root`).
        store: an open writable :class:`DemoStore`, or a path: an existing store is opened (its H
            and schema must match), a new one is created with ``chunk_size`` and the schema of the
            first imported episode.
        feature_map: store key -> LeRobot feature name; default :func:`so101_feature_map`.
            Video and image features must map to ``images/<camera>`` keys, the rest elsewhere.
        repo_id: the dataset's name for LeRobot (a label only: nothing is downloaded); defaults to
            ``local/<root dir name>``. With ``root=None`` it also names the folder read.
        task: the task name in the store; defaults to ``repo_id``.
        episodes: the ``episode_index`` values to import (default all, in order).
        image_size: ``(H, W)`` to resize every camera to (antialiased); default as recorded.
        success: the success flag stored for every imported episode (LeRobot records none).
    """
    root = dataset_root(root, repo_id)
    info = read_info(root)
    repo_id = repo_id or f"local/{root.name}"
    mapping = _check_feature_map(feature_map or so101_feature_map(info), info["features"], root)
    _require_columns(root, [name for name in dict.fromkeys(mapping.values())
                            if info["features"][name]["dtype"] != "video"], mapping)
    reader_type = _V30Reader if info["codebase_version"] == "v3.0" else _V21Reader
    reader = reader_type(root, repo_id, info, list(dict.fromkeys(mapping.values())))
    wanted = list(range(reader.num_episodes)) if episodes is None else [int(e) for e in episodes]
    for e in wanted:
        if not 0 <= e < reader.num_episodes:
            raise IndexError(f"episodes: {e} out of range; {root} holds episodes 0..{reader.num_episodes - 1}")
    kinds = {name: info["features"][name]["dtype"] for name in mapping.values()}
    task = task or repo_id
    task_info = {
        "source": "lerobot",
        "repo_id": repo_id,
        "robot_type": reader.robot_type,
        "fps": reader.fps,
        "codebase_version": info["codebase_version"],
        "feature_map": {key_str(k): v for k, v in mapping.items()},
        "image_size": list(image_size) if image_size is not None else None,
        "source_fingerprint": source_fingerprint(root),
    }
    if isinstance(store, DemoStore) and chunk_size is not None and chunk_size != store.chunk_size:
        raise ValueError(f"chunk_size={chunk_size} but the given store holds H={store.chunk_size}")
    _refuse_a_second_import(store, root, task_info["source_fingerprint"])
    own_store = not isinstance(store, DemoStore)
    opened: DemoStore | None = store if isinstance(store, DemoStore) else None
    imported = frames = 0
    instructions: list[str] = []
    try:
        for e in wanted:
            where = f"{root} episode {e}"
            source = reader.episode(e, where)
            instruction = _episode_instruction(source.columns["task_index"], reader.task_texts, where)
            numeric = {key: name for key, name in mapping.items() if kinds[name] not in _VISUAL_DTYPES}
            td = TensorDict(
                {key: torch.from_numpy(np.ascontiguousarray(source.columns[name])) for key, name in numeric.items()},
                batch_size=[source.columns["timestamp"].shape[0]],
            )
            for key, name in mapping.items():
                if kinds[name] == "video":
                    file, start = source.videos[name]
                    ts = start + source.columns["timestamp"].astype(np.float64)  # [T] seconds into the file
                    hwc = _decode_span(file, ts, reader.tolerance_s, where)
                elif kinds[name] == "image":
                    hwc = source.images[name]
                else:
                    continue
                td.set(key, _images(hwc, image_size, f"{where} {name}"))
            if opened is None:
                opened = DemoStore.open_or_create(store, chunk_size, schema_from_episode(td))
            opened.add_episode(td, task=task, instruction=instruction, success=success, task_info=task_info)
            imported += 1
            frames += td.batch_size[0]
            instructions.append(instruction)
    finally:
        if own_store and opened is not None:
            opened.close()
    logger.info(
        "imported %d episodes (%d frames) of %s into %s; keys %s",
        imported,
        frames,
        root,
        getattr(opened, "path", store),
        {key_str(k): v for k, v in mapping.items()},
    )
    return LeRobotImportReport(imported, frames, tuple(instructions))


def source_fingerprint(root: Path) -> str:
    """sha256 over the dataset's ``meta/info.json`` and its data parquet files (paths and bytes; not the videos,
    whose frames the data table's timestamps index): the identity of an imported dataset, recorded in its
    task's info so a second import of it into the same store is refused."""
    digest = hashlib.sha256()
    for file in [root / "meta" / "info.json", *sorted((root / "data").rglob("*.parquet"))]:
        digest.update(str(file.relative_to(root)).encode() + b"\0")
        with open(file, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def _refuse_a_second_import(store: DemoStore | str | os.PathLike, root: Path, fingerprint: str) -> None:
    """Refuse to import a dataset the store already holds episodes of (a task recorded with the same
    ``source_fingerprint``): a second import doubles them, with copies on both sides of a train/val split."""
    if isinstance(store, DemoStore):
        tasks = store.tasks
    elif (Path(store) / METADATA).is_file():
        with DemoStore.open(store, verify=False) as opened:
            tasks = opened.tasks
    else:
        return
    for task in tasks:
        if task.info.get("source_fingerprint") == fingerprint:
            where = store.path if isinstance(store, DemoStore) else store
            raise FileExistsError(
                f"{where} already holds {task.num_episodes} episodes imported from {root} (task {task.name!r}, the "
                f"same source_fingerprint {fingerprint[:12]}...): importing it again would store every episode twice; "
                "expected a dataset this store does not hold yet (to import other episodes of it, import them "
                "together, episodes=[...], into a new store)")


def _episode_instruction(task_index: np.ndarray, task_texts: Mapping[int, str], where: str) -> str:
    ids = np.unique(task_index)
    if ids.shape[0] != 1:
        texts = [task_texts.get(int(i), f"<task_index {int(i)}>") for i in ids]
        raise LeRobotFormatError(
            f"{where}: frames carry {ids.shape[0]} tasks {texts}; a demo-store episode has one instruction"
        )
    if int(ids[0]) not in task_texts:
        raise LeRobotFormatError(f"{where}: task_index {int(ids[0])} is not in meta/tasks.parquet")
    return task_texts[int(ids[0])]
