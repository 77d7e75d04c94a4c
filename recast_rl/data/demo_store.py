"""A demonstration store on disk: one memory-mapped row per env step, written by whole episodes.

Layout of a store directory (see ``docs/data.md``)::

    <path>/
        metadata.json                 # the commit record: H, schema, row/episode counts, tasks, instructions
        frames/<key path>.memmap      # one flat file per field, rows [capacity, *shape], C order
        .lock                         # held (flock) by the one process writing the store

Crash safety: an episode's rows are written past the committed row count, flushed (fsync), and only
then is ``metadata.json`` replaced atomically (tmp file + fsync + ``os.replace``) with the new count.
A reader sees rows ``[0, num_rows)`` of the last commit; rows past it (a half-written episode) are
never visible and are overwritten by the next episode. The files grow (sparse ``truncate``) when the
capacity is reached, before the commit that needs the room.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import MemoryMappedTensor, NonTensorStack, TensorDict, TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import TensorDictReplayBuffer, TensorStorage
from torchrl.envs.transforms import Transform

from recast_rl import keys
from recast_rl.core.atomic import read_json_record, write_text_atomic
from recast_rl.core.lock import LOCK_NAME, DirectoryLock
from recast_rl.data.chunks import action_chunks
from recast_rl.data.schema import (
    FieldSpec,
    SchemaError,
    builtin_fields,
    check_episode,
    diff_schemas,
    key_str,
    make_schema,
)

logger = logging.getLogger(__name__)

FORMAT = "recast-rl-demo-store"
VERSION = 1
METADATA = "metadata.json"
FRAMES_DIR = "frames"

_MIN_CAPACITY = 1024


class StoreCorruptedError(RuntimeError):
    """The store on disk is damaged: unreadable metadata, missing or short files, inconsistent rows."""


class StoreNotFoundError(FileNotFoundError):
    """No demo store at the path: it does not exist, or holds no committed store (no ``metadata.json``)."""


class StoreMismatchError(SchemaError):
    """The store is intact but was opened with another chunk size H or schema than it holds."""


@dataclass(frozen=True)
class TaskInfo:
    """One task of a multi-task store."""

    task_id: int
    name: str
    num_episodes: int
    next_seed: int  # one past the largest seed committed for this task (where to resume)
    info: dict  # free-form, JSON-serialisable (e.g. the env config it was collected with)


@dataclass(frozen=True)
class EpisodeInfo:
    """One committed episode: rows ``[start, start + length)`` of the store."""

    episode: int
    task_id: int
    start: int
    length: int
    instruction_id: int
    success: bool


@dataclass(frozen=True)
class EpisodeSplit:
    """Episode ids of a train/validation split (int64 tensors)."""

    train: torch.Tensor
    val: torch.Tensor


def _write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON so that ``path`` holds either the old or the new content, never a mix."""
    write_text_atomic(path, json.dumps(obj, indent=1))


def _field_file(key: NestedKey) -> str:
    key = unravel_key(key)
    parts = key if isinstance(key, tuple) else (key,)
    return "/".join((FRAMES_DIR, *parts)) + ".memmap"


class InstructionText(Transform):
    """Replay-buffer transform: ``instruction_id`` (int64 [*B]) -> ``instruction`` text [*B]."""

    def __init__(self, instructions: Sequence[str]):
        super().__init__(in_keys=[keys.INSTRUCTION_ID], out_keys=[keys.INSTRUCTION])
        self.instructions = list(instructions)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        ids = tensordict.get(keys.INSTRUCTION_ID)
        table = self.instructions

        def text(x: Any) -> Any:
            return [text(v) for v in x] if isinstance(x, list) else table[x]

        texts = text(ids.tolist())
        if ids.ndim == 0:
            tensordict.set_non_tensor(keys.INSTRUCTION, texts)
        else:
            tensordict.set(keys.INSTRUCTION, NonTensorStack.from_list(texts))
        return tensordict

    _call = forward


class DemoStore:
    """Demonstrations as one row per env step in memory-mapped files, with H-step action chunks.

    Create with :meth:`create`, reopen with :meth:`open`, write with :meth:`add_episode`. Rows are
    read through TorchRL: :meth:`replay_buffer` (frames) and :meth:`window_sampler` ([B, T] windows).
    A store holds one chunk size H; opening it with another fails (chunks are computed at write time).

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> frames = TensorDict({"proprio": torch.randn(5, 3), "action": torch.randn(5, 2)}, batch_size=[5])
        >>> path = tempfile.mkdtemp() + "/store"
        >>> with DemoStore.create(path, 2, {"proprio": ((3,), torch.float32), "action": ((2,), torch.float32)}) as s:
        ...     s.add_episode(frames, task="push", instruction="push the cube", success=True, seed=0, durable=False)
        0
        >>> with DemoStore.open(path) as store:
        ...     episode = store.episode(0)
        ...     (store.num_rows, tuple(episode["action_chunk"].shape), episode["instruction"])
        (5, (5, 2, 2), 'push the cube')
    """

    def __init__(self, path: Path, meta: dict, *, writable: bool):
        self.path = path
        self._meta = meta
        self._writable = writable
        self._lock: DirectoryLock | None = None
        self.chunk_size: int = meta["chunk_size"]
        self.schema: tuple[FieldSpec, ...] = tuple(FieldSpec.from_json(f) for f in meta["fields"])
        action = next(s for s in self.schema if s.key == keys.ACTION)
        self._all_fields = self.schema + builtin_fields(self.chunk_size, action)
        self._frames = self._map(meta["capacity"])
        self._episodes: list[EpisodeInfo] | None = None

    # --- creating and opening -------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        chunk_size: int,
        schema: Mapping[NestedKey, tuple[Iterable[int], torch.dtype]] | Iterable[FieldSpec],
        *,
        capacity: int = 16384,
        info: dict | None = None,
        lock: DirectoryLock | None = None,
    ) -> DemoStore:
        """Create an empty store (the directory must not exist or be empty).

        The store's writer lock is taken first (a concurrent creation of the same directory is refused with
        :class:`~recast_rl.core.lock.DirectoryLockedError`), then the directory is checked under it: what an
        interrupted creation left (``frames/`` files that hold no data, no ``metadata.json``) is removed
        with a warning; anything else is refused (:meth:`_require_creatable`).

        Args:
            path: the store directory.
            chunk_size: H, the action-chunk length the store precomputes per frame.
            schema: recorded per-frame fields, ``{key: (shape, dtype)}`` without the time dim;
                must contain ``action`` ``[d_a]``. See :func:`recast_rl.data.schema.make_schema`.
            capacity: initial room in rows (env steps); files grow by doubling when full.
            info: free-form JSON-serialisable metadata kept with the store.
            lock: the store directory's writer lock, already held by the caller (e.g. a collection that took
                it before simulating); default: taken here.
        """
        if chunk_size < 1:
            raise ValueError(f"chunk_size (H) must be >= 1, got {chunk_size}")
        path = Path(path)
        fields = make_schema(schema)
        if (path / METADATA).exists():  # a committed store, whoever holds its lock
            raise DemoStore._existing_store(path)
        lock = lock if lock is not None else DirectoryLock(path, "the demo store")
        lock.acquire()  # before the directory is looked at: two creations of one directory never interleave
        try:
            return cls._create_locked(path, chunk_size, fields, capacity, info, lock)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def _create_locked(cls, path: Path, chunk_size: int, fields: tuple[FieldSpec, ...], capacity: int,
                       info: dict | None, lock: DirectoryLock) -> DemoStore:
        """:meth:`create`'s work, under the store's writer lock."""
        cls._require_creatable(path)
        capacity = max(int(capacity), _MIN_CAPACITY)
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "chunk_size": int(chunk_size),
            "fields": [f.to_json() for f in fields],
            "capacity": capacity,
            "num_rows": 0,
            "num_episodes": 0,
            "last_episode_rows": [0, 0],
            "tasks": [],
            "instructions": [],
            "info": dict(info or {}),
        }
        path.mkdir(parents=True, exist_ok=True)
        action = next(s for s in fields if s.key == keys.ACTION)
        for spec in fields + builtin_fields(chunk_size, action):
            file = path / _field_file(spec.key)
            file.parent.mkdir(parents=True, exist_ok=True)
            with open(file, "wb") as f:
                f.truncate(capacity * spec.row_bytes)  # sparse: costs no disk until written
        _write_json_atomic(path / METADATA, meta)
        logger.info("created demo store %s (H=%d, %d recorded fields)", path, chunk_size, len(fields))
        store = cls(path, meta, writable=True)
        store._lock = lock
        return store

    @staticmethod
    def _existing_store(path: Path) -> FileExistsError:
        return FileExistsError(f"cannot create a demo store in {path}: the directory is not empty, it holds a store "
                               f"({path / METADATA}); open it (DemoStore.open, or collect_demos/import into it to add "
                               "episodes)")

    @staticmethod
    def _require_creatable(path: Path) -> None:
        """Under the writer lock: ``path`` holds nothing but the lock, or what an interrupted creation left,
        which is removed (its creator is gone, since the lock was free). An interrupted creation is ``frames/``
        of ``.memmap`` files that hold no data (sparse: no block allocated) and no ``metadata.json``, so no
        episode was ever committed. Anything else is refused, naming what the directory holds."""
        entries = sorted(p.name for p in path.iterdir() if p.name != LOCK_NAME)
        leftovers = [n for n in entries if n.startswith(f".{METADATA}.") and n.endswith(".tmp")]
        entries = [n for n in entries if n not in leftovers]
        if not entries and not leftovers:
            return
        if METADATA in entries:
            raise DemoStore._existing_store(path)
        frames = path / FRAMES_DIR
        files = [f for f in frames.rglob("*") if not f.is_dir()] if frames.is_dir() else []
        uncommitted = entries in ([FRAMES_DIR], []) and all(f.suffix == ".memmap" and f.stat().st_blocks == 0
                                                             for f in files)
        if not uncommitted:
            hint = (f" and its {FRAMES_DIR}/ files hold data: an interrupted creation or a damaged store whose "
                    f"{METADATA} is gone; nothing was removed: move or delete {path} to create a store there"
                    if FRAMES_DIR in entries else ": expected a new or empty directory for the store")
            raise FileExistsError(f"cannot create a demo store in {path}: the directory is not empty (it holds "
                                  f"{entries}, no {METADATA}){hint}")
        logger.warning("%s: removing what an interrupted store creation left (%s/ with %d empty field files, no %s: "
                       "no episode was committed) before creating the store", path, FRAMES_DIR, len(files), METADATA)
        if frames.is_dir():
            shutil.rmtree(frames)
        for name in leftovers:
            (path / name).unlink(missing_ok=True)

    @classmethod
    def open(
        cls,
        path: str | os.PathLike,
        chunk_size: int | None = None,
        schema: Mapping[NestedKey, tuple[Iterable[int], torch.dtype]] | Iterable[FieldSpec] | None = None,
        *,
        writable: bool = False,
        verify: bool = True,
    ) -> DemoStore:
        """Open an existing store.

        Args:
            chunk_size: the H the caller expects; ``None`` accepts the stored one.
            schema: the recorded fields the caller expects; ``None`` accepts the stored ones.
            writable: open for :meth:`add_episode` (takes the store's writer lock).
            verify: check the committed rows' bookkeeping columns against the metadata (episode ids
                contiguous, frame indices 0..T-1, ``is_init`` exactly at frame 0, each row's action-chunk
                mask ending with its episode, the episodes' task and instruction ids); reads 6 small columns.

        Raises:
            StoreNotFoundError: no store at ``path`` (missing, or no ``metadata.json`` committed there).
            StoreCorruptedError: unreadable metadata, missing/short files, inconsistent row counts.
            StoreMismatchError: another H or schema than the store holds.
        """
        path = Path(path)
        meta = cls._read_metadata(path)
        if chunk_size is not None and chunk_size != meta["chunk_size"]:
            raise StoreMismatchError(
                f"chunk_size: the store {path} holds action chunks of H={meta['chunk_size']}, "
                f"requested H={chunk_size}; open it with chunk_size=None or {meta['chunk_size']}, "
                f"or collect/import into a new store with H={chunk_size}"
            )
        if schema is not None:
            stored = tuple(FieldSpec.from_json(f) for f in meta["fields"])
            diff = diff_schemas(stored, make_schema(schema))
            if diff:
                raise StoreMismatchError(f"schema of {path} differs from the expected one:\n  " + "\n  ".join(diff))
        cls._check_files(path, meta)
        store = cls(path, meta, writable=False)
        if verify:
            store._verify_rows()
        return store._acquire_lock() if writable else store

    @classmethod
    def open_or_create(
        cls,
        path: str | os.PathLike,
        chunk_size: int | None,
        schema: Mapping[NestedKey, tuple[Iterable[int], torch.dtype]] | Iterable[FieldSpec],
        **create_kwargs: Any,
    ) -> DemoStore:
        """Open ``path`` for writing if it holds a store (same H and schema), else create it.

        ``chunk_size=None`` accepts an existing store's H; creating a new store needs it.
        """
        if (Path(path) / METADATA).exists():
            return cls.open(path, chunk_size, schema, writable=True)
        if chunk_size is None:
            raise ValueError(f"chunk_size (H) is needed to create a new store at {path}")
        try:
            return cls.create(path, chunk_size, schema, **create_kwargs)
        except FileExistsError:
            if (Path(path) / METADATA).exists():  # another process created it meanwhile, and is done with it
                return cls.open(path, chunk_size, schema, writable=True)
            raise

    @staticmethod
    def _read_metadata(path: Path) -> dict:
        file = path / METADATA
        if not path.exists():
            raise StoreNotFoundError(f"no demo store at {path}: the path does not exist (collect one with "
                                     "recipes/collect_demos.py, or check data=/the path)")
        if not file.is_file():
            raise StoreNotFoundError(f"{file} does not exist: {path} is not a demo store (or was never committed)")
        meta = read_json_record(file, record_format=FORMAT, version=VERSION, error=StoreCorruptedError,
                                what="the store's commit record")
        required = {
            "chunk_size": int,
            "fields": list,
            "capacity": int,
            "num_rows": int,
            "num_episodes": int,
            "last_episode_rows": list,
            "tasks": list,
            "instructions": list,
            "info": dict,
        }
        for name, typ in required.items():
            if not isinstance(meta.get(name), typ):
                raise StoreCorruptedError(f"{file}: entry {name!r} is {meta.get(name)!r}, expected a {typ.__name__}")
        if not 0 <= meta["num_rows"] <= meta["capacity"]:
            raise StoreCorruptedError(f"{file}: num_rows={meta['num_rows']} outside [0, capacity={meta['capacity']}]")
        if not 0 <= meta["num_episodes"] <= meta["num_rows"]:
            raise StoreCorruptedError(f"{file}: num_episodes={meta['num_episodes']} but num_rows={meta['num_rows']}")
        task_total = sum(t["num_episodes"] for t in meta["tasks"])
        if task_total != meta["num_episodes"]:
            raise StoreCorruptedError(
                f"{file}: the tasks' episode counts sum to {task_total}, num_episodes={meta['num_episodes']}"
            )
        try:
            make_schema(FieldSpec.from_json(f) for f in meta["fields"])
        except (KeyError, TypeError, SchemaError) as e:
            raise StoreCorruptedError(f"{file}: invalid field list ({e})") from e
        return meta

    @staticmethod
    def _check_files(path: Path, meta: dict) -> None:
        """Every field's file holds exactly ``capacity`` rows of its ``row_bytes``: a file of another size
        means a field whose recorded shape or dtype no longer matches its data (it would be read
        misaligned). The one exception is a growth the process was killed in (``_grow`` truncates the
        files in field order, then commits): a leading run of files all grown to the same >= 2 x capacity
        rows, which are accepted with a warning (the rows past the capacity are never read)."""
        fields = tuple(FieldSpec.from_json(f) for f in meta["fields"])
        action = next(s for s in fields if s.key == keys.ACTION)
        capacity = meta["capacity"]
        grown: int | None = None  # rows of the files an interrupted _grow already truncated
        growing = True
        for spec in fields + builtin_fields(meta["chunk_size"], action):
            file = path / _field_file(spec.key)
            if not file.is_file():
                raise StoreCorruptedError(f"field {key_str(spec.key)}: data file {file} is missing")
            expected = capacity * spec.row_bytes
            size = file.stat().st_size
            if size == expected:
                growing = False
                continue
            rows, rest = divmod(size, spec.row_bytes)
            if growing and size > expected and rest == 0 and rows >= 2 * capacity and grown in (None, rows):
                grown = rows
                continue
            raise StoreCorruptedError(
                f"field {key_str(spec.key)}: data file {file} holds {size} bytes, expected {expected} exactly "
                f"(capacity {capacity} rows x {spec.row_bytes} bytes of shape {list(spec.shape)} {spec.dtype}): "
                + ("truncated, or " if size < expected else "") + "the recorded shape or dtype is not the data's"
            )
        if grown is not None:
            logger.warning("%s: some data files already hold %d rows, the metadata says capacity %d: a growth "
                           "was interrupted (the extra rows are unused)", path, grown, capacity)

    def _map(self, capacity: int) -> TensorDict:
        # [capacity, *shape] per field, memory-mapped read/write onto the store's files
        frames = TensorDict(batch_size=[capacity])
        for spec in self._all_fields:
            frames.set(
                spec.key,
                MemoryMappedTensor.from_filename(
                    str(self.path / _field_file(spec.key)), dtype=spec.dtype, shape=(capacity, *spec.shape)
                ),
            )
        return frames

    def _verify_rows(self) -> None:
        n = self.num_rows
        episode = self._frames.get(keys.EPISODE)[:n]
        frame = self._frames.get(keys.FRAME_INDEX)[:n]
        is_init = self._frames.get(keys.IS_INIT)[:n, 0]
        ids, counts = torch.unique_consecutive(episode, return_counts=True)
        if ids.numel() != self.num_episodes or not torch.equal(ids, torch.arange(ids.numel())):
            raise StoreCorruptedError(
                f"{self.path}: committed rows hold episode ids {ids[:8].tolist()}... ({ids.numel()} runs), "
                f"expected ids 0..{self.num_episodes - 1} in order (metadata num_episodes={self.num_episodes})"
            )
        starts = torch.cumsum(counts, 0) - counts
        last = [int(starts[-1]), n] if n else [0, 0]
        if last != self._meta["last_episode_rows"]:
            raise StoreCorruptedError(
                f"{self.path}: row count mismatch: metadata num_rows={n} makes the last episode span rows "
                f"{last[0]}..{last[1]}, but it was committed as rows "
                f"{self._meta['last_episode_rows'][0]}..{self._meta['last_episode_rows'][1]}"
            )
        expected_frame = torch.arange(n) - torch.repeat_interleave(starts, counts)
        if not torch.equal(frame, expected_frame):
            bad = int((frame != expected_frame).nonzero()[0])
            raise StoreCorruptedError(
                f"{self.path}: row {bad} has frame_index {int(frame[bad])}, expected {int(expected_frame[bad])}"
            )
        if not torch.equal(is_init, expected_frame == 0):
            bad = int((is_init != (expected_frame == 0)).nonzero()[0])
            raise StoreCorruptedError(
                f"{self.path}: row {bad} has is_init={bool(is_init[bad])} at frame {int(frame[bad])}"
            )
        # where each episode ends: the action-chunk mask of row t holds min(H, rows left in its episode) steps,
        # so a num_rows / last_episode_rows edited down (a cut episode) is found
        remaining = torch.repeat_interleave(counts, counts) - expected_frame  # [n]
        valid = self._frames.get(keys.ACTION_CHUNK_MASK)[:n].sum(-1)  # [n]
        expected_valid = remaining.clamp_max(self.chunk_size)
        if not torch.equal(valid, expected_valid):
            bad = int((valid != expected_valid).nonzero()[0])
            episode_of = int(episode[bad])
            raise StoreCorruptedError(
                f"{self.path}: row {bad} (episode {episode_of}, frame {int(frame[bad])}) has {int(valid[bad])} valid "
                f"action-chunk steps, expected {int(expected_valid[bad])}: episode {episode_of} was stored with "
                f"another length than the metadata's rows give it ({int(counts[episode_of])}; num_rows={n}, "
                f"last_episode_rows={self._meta['last_episode_rows']}): was the metadata edited?"
            )
        # the task and instruction tables: every episode's ids exist, the tasks' counts are the episodes'
        task = self._frames.get(keys.TASK_ID)[:n][starts] if n else torch.zeros(0, dtype=torch.int64)
        instruction = self._frames.get(keys.INSTRUCTION_ID)[:n][starts] if n else torch.zeros(0, dtype=torch.int64)
        tasks = self._meta["tasks"]
        recorded = {int(t["task_id"]): int(t["num_episodes"]) for t in tasks}
        found = {t: int((task == t).sum()) for t in recorded}
        if not bool(torch.isin(task, torch.tensor(sorted(recorded), dtype=torch.int64)).all()) or found != recorded:
            raise StoreCorruptedError(
                f"{self.path}: the episodes' task ids count {found} episodes per task (ids {task.unique().tolist()}), "
                f"the metadata's tasks say {recorded}"
            )
        if instruction.numel() and (int(instruction.min()) < 0 or int(instruction.max()) >= len(self.instructions)):
            raise StoreCorruptedError(
                f"{self.path}: episodes use instruction ids {instruction.unique().tolist()}, the metadata holds "
                f"{len(self.instructions)} instructions"
            )

    # --- writer lock ----------------------------------------------------------------------------
    def _acquire_lock(self) -> DemoStore:
        self._lock = DirectoryLock(self.path, "the demo store").acquire()
        self._writable = True
        return self

    def close(self) -> None:
        """Release the writer lock (the store stays usable for reading)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        self._writable = False

    def __enter__(self) -> DemoStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- reading --------------------------------------------------------------------------------
    @property
    def num_rows(self) -> int:
        return self._meta["num_rows"]

    def __len__(self) -> int:
        """Committed frames (env steps)."""
        return self.num_rows

    @property
    def num_episodes(self) -> int:
        return self._meta["num_episodes"]

    @property
    def capacity(self) -> int:
        return self._meta["capacity"]

    @property
    def tasks(self) -> list[TaskInfo]:
        return [TaskInfo(**t) for t in self._meta["tasks"]]

    @property
    def instructions(self) -> list[str]:
        return list(self._meta["instructions"])

    @property
    def info(self) -> dict:
        return dict(self._meta["info"])

    def task_id(self, name: str) -> int:
        for t in self._meta["tasks"]:
            if t["name"] == name:
                return t["task_id"]
        raise KeyError(f"task {name!r} is not in the store; tasks: {[t['name'] for t in self._meta['tasks']]}")

    def episodes(self) -> list[EpisodeInfo]:
        """Every committed episode, in id order."""
        if self._episodes is None:
            n = self.num_rows
            episode = self._frames.get(keys.EPISODE)[:n]
            _, counts = torch.unique_consecutive(episode, return_counts=True)
            starts = (torch.cumsum(counts, 0) - counts).tolist()
            task = self._frames.get(keys.TASK_ID)[:n][starts].tolist() if n else []
            instr = self._frames.get(keys.INSTRUCTION_ID)[:n][starts].tolist() if n else []
            success = self._frames.get(keys.EPISODE_SUCCESS)[:n][starts].tolist() if n else []
            self._episodes = [
                EpisodeInfo(i, task[i], starts[i], int(counts[i]), instr[i], bool(success[i]))
                for i in range(len(starts))
            ]
        return list(self._episodes)

    def episode_tasks(self) -> dict[int, int]:
        """``{episode id: task id}`` of every committed episode (``window_sampler(balance_by=...)``)."""
        return {e.episode: e.task_id for e in self.episodes()}

    def frames(self, fields: Sequence[NestedKey] | None = None) -> TensorDict:
        """The committed rows ``[num_rows]`` as a memory-mapped TensorDict view (no copy).

        ``fields`` selects fields (e.g. skip images when computing statistics). Writing into the
        view writes the store's files: treat it as read-only.
        """
        view = self._frames[: self.num_rows]
        return view.select(*fields) if fields is not None else view

    def episode(self, episode: int) -> TensorDict:
        """One episode's frames ``[T]`` (a copy), with its instruction text under ``instruction``."""
        eps = self.episodes()
        if not 0 <= episode < len(eps):
            raise IndexError(f"episode {episode} out of range: the store holds {len(eps)} episodes")
        e = eps[episode]
        td = self._frames[e.start : e.start + e.length].clone()  # [T]
        td.set_non_tensor(keys.INSTRUCTION, self._meta["instructions"][e.instruction_id])
        return td

    def replay_buffer(
        self,
        *,
        sampler: Any = None,
        batch_size: int | None = None,
        fields: Sequence[NestedKey] | None = None,
        **kwargs: Any,
    ) -> TensorDictReplayBuffer:
        """A ``TensorDictReplayBuffer`` over the committed rows (a snapshot: later commits are not seen).

        The storage is a ``TensorStorage`` over the memory-mapped files, so sampling reads only the
        sampled rows from disk. Samples carry the instruction text under ``instruction``.
        """
        if fields is None or keys.INSTRUCTION_ID in {unravel_key(k) for k in fields}:
            kwargs.setdefault("transform", InstructionText(self.instructions))
        if sampler is not None:
            kwargs["sampler"] = sampler
        if self.num_rows == 0:
            raise ValueError(f"{self.path} holds no committed frames; nothing to sample")
        return TensorDictReplayBuffer(storage=TensorStorage(self.frames(fields)), batch_size=batch_size, **kwargs)

    def window_sampler(
        self,
        window: int,
        batch_size: int,
        *,
        stride: int = 1,
        episodes: Sequence[int] | torch.Tensor | None = None,
        anchor: str = "random",
        strict_length: bool = True,
        fields: Sequence[NestedKey] | None = None,
        generator: torch.Generator | None = None,
        balance_by: Mapping[int, Hashable] | None = None,
        **rb_kwargs: Any,
    ) -> TensorDictReplayBuffer:
        """A replay buffer whose ``sample()`` gives ``[batch_size, window]`` windows of frames.

        Window b holds frames ``t_b, t_b + stride, ..., t_b + (window - 1) * stride`` of one episode;
        windows never cross episodes and stored ``is_init`` flags are left untouched (TorchRL's
        ``SliceSampler(init_key=None)`` semantics). See :class:`EpisodeWindowSampler` for
        ``anchor`` ("random" | "start"), ``strict_length`` and ``balance_by`` (episode id -> group with
        equal window shares, e.g. :meth:`episode_tasks`); ``episodes`` restricts sampling to
        those ids (e.g. one side of :meth:`split_episodes`). ``batch_size`` counts windows (B);
        ``rb_kwargs`` go to ``TensorDictReplayBuffer`` (e.g. ``prefetch``, ``pin_memory``).
        """
        from recast_rl.data.windows import EpisodeWindowSampler

        if fields is not None:
            fields = list({unravel_key(k) for k in (*fields, keys.EPISODE, keys.INSTRUCTION_ID)})
        sampler = EpisodeWindowSampler(
            window,
            stride=stride,
            anchor=anchor,
            strict_length=strict_length,
            episodes=episodes,
            generator=generator,
            balance_by=balance_by,
        )
        # the sampler draws batch_size // window windows; the buffer's batch is counted in frames
        return self.replay_buffer(sampler=sampler, batch_size=batch_size * window, fields=fields, **rb_kwargs)

    def split_episodes(self, val_fraction: float, seed: int = 0) -> EpisodeSplit:
        """Split episode ids into train/validation, stratified by task, reproducible from ``seed``.

        Each task with at least two episodes gives ``max(1, round(val_fraction * n))`` of them to
        validation when ``val_fraction > 0`` (and keeps at least one for training).
        """
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in [0, 1), got {val_fraction}")
        gen = torch.Generator().manual_seed(seed)
        by_task: dict[int, list[int]] = {}
        for e in self.episodes():
            by_task.setdefault(e.task_id, []).append(e.episode)
        train: list[int] = []
        val: list[int] = []
        for task_id in sorted(by_task):
            ids = torch.tensor(by_task[task_id])[torch.randperm(len(by_task[task_id]), generator=gen)]
            n_val = 0
            if val_fraction > 0 and len(ids) >= 2:
                n_val = min(max(1, round(val_fraction * len(ids))), len(ids) - 1)
            val += ids[:n_val].tolist()
            train += ids[n_val:].tolist()
        return EpisodeSplit(
            torch.tensor(sorted(train), dtype=torch.int64), torch.tensor(sorted(val), dtype=torch.int64)
        )

    # --- writing --------------------------------------------------------------------------------
    def add_episode(
        self,
        episode: TensorDictBase,
        *,
        task: str,
        instruction: str,
        success: bool = True,
        seed: int | None = None,
        task_info: dict | None = None,
        durable: bool = True,
    ) -> int:
        """Append one whole episode ``[T]`` and commit it; returns its episode id.

        Args:
            episode: TensorDict ``[T]`` with exactly the store's recorded fields (``action`` is the
                per-step action ``[T, d_a]``); the store adds the built-in fields.
            task: task name (e.g. the env config name); new names are added to the task table.
            instruction: the episode's instruction text; new texts are added to the table.
            success: whether the episode ended in success (stored per frame).
            seed: the episode's reset seed; the task's ``next_seed`` becomes ``max(next_seed, seed + 1)``.
            task_info: JSON-serialisable info recorded with a *new* task (ignored for known tasks
                only if equal; a different value raises).
            durable: fsync the data files before committing (off only for throwaway stores).
        """
        if not self._writable:
            raise RuntimeError(f"{self.path} was opened read-only; use DemoStore.open(..., writable=True)")
        if not isinstance(instruction, str):
            raise TypeError(f"instruction must be a str, got {type(instruction).__name__}")
        length = check_episode(episode, self.schema)
        task_entry = self._task_entry(task, task_info)
        instruction_id = self._instruction_id(instruction)
        start = self.num_rows
        episode_id = self.num_episodes
        if start + length > self.capacity:
            self._grow(start + length)

        chunk, chunk_mask = action_chunks(episode.get(keys.ACTION), self.chunk_size)  # [T, H, d_a], [T, H]
        frame_index = torch.arange(length)  # [T]
        built = {
            keys.TASK_ID: torch.full((length,), task_entry["task_id"], dtype=torch.int64),
            keys.EPISODE: torch.full((length,), episode_id, dtype=torch.int64),
            keys.FRAME_INDEX: frame_index,
            keys.IS_INIT: (frame_index == 0).unsqueeze(-1),  # [T, 1]
            keys.INSTRUCTION_ID: torch.full((length,), instruction_id, dtype=torch.int64),
            keys.EPISODE_SUCCESS: torch.full((length,), bool(success)),
            keys.ACTION_CHUNK: chunk,
            keys.ACTION_CHUNK_MASK: chunk_mask,
        }
        rows = slice(start, start + length)
        for spec in self._all_fields:
            value = built[spec.key] if spec.key in built else episode.get(spec.key)
            self._frames.get(spec.key)[rows].copy_(value)
        if durable:
            self._fsync_files()

        meta = dict(self._meta)
        meta["num_rows"] = start + length
        meta["num_episodes"] = episode_id + 1
        meta["last_episode_rows"] = [start, start + length]
        meta["tasks"] = [dict(t) for t in self._meta["tasks"]]
        meta["instructions"] = list(self._meta["instructions"])
        if task_entry["task_id"] == len(meta["tasks"]):
            meta["tasks"].append(task_entry)
        if instruction_id == len(meta["instructions"]):
            meta["instructions"].append(instruction)
        entry = meta["tasks"][task_entry["task_id"]]
        entry["num_episodes"] += 1
        if seed is not None:
            entry["next_seed"] = max(entry["next_seed"], int(seed) + 1)
        _write_json_atomic(self.path / METADATA, meta)  # the commit
        self._meta = meta
        if self._episodes is not None:
            self._episodes.append(
                EpisodeInfo(episode_id, entry["task_id"], start, length, instruction_id, bool(success))
            )
        logger.debug("committed episode %d (%s, %d frames)", episode_id, task, length)
        return episode_id

    def _task_entry(self, name: str, info: dict | None) -> dict:
        for t in self._meta["tasks"]:
            if t["name"] == name:
                if info is not None and json.loads(json.dumps(info)) != t["info"]:
                    raise ValueError(
                        f"task {name!r}: task_info {info!r} differs from the stored {t['info']!r}; "
                        "use another task name for another configuration"
                    )
                return t
        return {
            "task_id": len(self._meta["tasks"]),
            "name": name,
            "num_episodes": 0,
            "next_seed": 0,
            "info": json.loads(json.dumps(info or {})),
        }

    def _instruction_id(self, text: str) -> int:
        table = self._meta["instructions"]
        return table.index(text) if text in table else len(table)

    def _fsync_files(self) -> None:
        for spec in self._all_fields:
            fd = os.open(self.path / _field_file(spec.key), os.O_RDWR)
            try:
                os.fsync(fd)  # flushes the pages dirtied through the shared mapping (same inode)
            finally:
                os.close(fd)

    def _grow(self, needed: int) -> None:
        capacity = max(2 * self.capacity, needed)
        for spec in self._all_fields:
            with open(self.path / _field_file(spec.key), "r+b") as f:
                f.truncate(capacity * spec.row_bytes)
        meta = dict(self._meta, capacity=capacity)
        _write_json_atomic(self.path / METADATA, meta)
        self._meta = meta
        self._frames = self._map(capacity)
        logger.info("grew demo store %s to %d rows", self.path, capacity)

    def __repr__(self) -> str:
        return (
            f"DemoStore({str(self.path)!r}, H={self.chunk_size}, episodes={self.num_episodes}, "
            f"frames={self.num_rows}, tasks={[t['name'] for t in self._meta['tasks']]})"
        )
