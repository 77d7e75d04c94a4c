"""Fast-state snapshots: one env's W saved after a rollout and imported into another task's episodes.

The Similar-/Other-task state studies (paper Sec. 4.2, App. A.4) initialise a target episode with the
final fast state W_end of one complete source rollout. A snapshot is that state plus what is needed
to refuse importing it where it means nothing: the memory kind, the per-field shapes, the policy
config and a fingerprint of the memory's parameters (a state is only meaningful when read and
written through the projections of the policy that produced it).

On disk a snapshot is a directory::

    <path>/
        snapshot.json        format, version, memory_kind, state_shapes, policy_config,
                             memory_fingerprint, state_sha256, meta (free JSON: source task, seed ...)
        state.safetensors    w1, b1, w2, b2: float32, one env (no batch dim)

It is written into a sibling temp directory, fsync'ed, then moved into place (the way
:mod:`recast_rl.checkpoint` writes checkpoints); nothing is unpickled on load.

Public API: :class:`FastStateSnapshot`, :func:`snapshot_from_policy_state`, :func:`save_fast_state`,
:func:`load_fast_state`, :class:`FastStateSnapshotError`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_tensors
from safetensors.torch import save as tensors_to_bytes
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from recast_rl import keys
from recast_rl.core.atomic import fsync_path, json_differences, read_json_record, replace_directory, write_text_atomic
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)

FORMAT = "recast-rl-fast-state"
VERSION = 1
RECORD = "snapshot.json"
STATE_FILE = "state.safetensors"
STATEFUL_KINDS: tuple[str, ...] = ("shared", "layer_local")
_RECORD_ENTRIES = ("memory_kind", "state_shapes", "policy_config", "memory_fingerprint", "state_sha256", "meta")


class FastStateSnapshotError(ValueError):
    """A snapshot is malformed, damaged, or does not fit the policy it is given to."""


@dataclasses.dataclass
class FastStateSnapshot:
    """One env's fast state W and the record of the policy that produced it.

    Checked on construction: ``state`` is an unbatched CPU TensorDict holding exactly the fields
    ``state_shapes`` names, float32 and finite; ``meta`` is JSON (stored as its JSON round trip).
    """

    state: TensorDict
    """w1 [*P, M, Hd], b1 [*P, Hd], w2 [*P, Hd, M], b2 [*P, M]; *P = () shared, (J,) layer-local."""
    memory_kind: str
    """"shared" or "layer_local" (Matched Base has no state)."""
    state_shapes: dict[str, tuple[int, ...]]
    """Per-field shape, as ``policy.memory.state_shapes()`` gave it."""
    policy_config: dict[str, Any]
    """``PolicyConfig.to_dict()`` of the policy that produced the state."""
    memory_fingerprint: str
    """sha256 of the memory's parameters (W_0, projections, gates, step size): :func:`memory_fingerprint`."""
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Free JSON record: source task, episode seed, policy calls, checkpoint path, outcome ..."""

    def __post_init__(self) -> None:
        if self.memory_kind not in STATEFUL_KINDS:
            raise FastStateSnapshotError(
                f"memory_kind={self.memory_kind!r} is invalid: expected one of {STATEFUL_KINDS} "
                "(a Matched Base policy, memory_kind='none', has no fast state)")
        if not isinstance(self.state, TensorDictBase) or tuple(self.state.batch_size) != ():
            got = tuple(self.state.batch_size) if isinstance(self.state, TensorDictBase) else type(self.state).__name__
            raise FastStateSnapshotError(f"state has batch size {got}: expected an unbatched TensorDict (one env); "
                                         "use snapshot_from_policy_state to pick one env of a batch")
        self.state_shapes = {name: tuple(shape) for name, shape in self.state_shapes.items()}
        if set(self.state_shapes) != set(keys.FAST_STATE_FIELDS):
            raise FastStateSnapshotError(f"state_shapes names {sorted(self.state_shapes)}: expected the fields "
                                         f"{sorted(keys.FAST_STATE_FIELDS)}")
        check_state_fields(_fields(self.state), self.state_shapes, source="the snapshot's state")
        devices = sorted({str(value.device) for value in _fields(self.state).values()})
        if devices != ["cpu"]:
            raise FastStateSnapshotError(f"state is on {devices}: expected the CPU "
                                         "(snapshot_from_policy_state moves it there)")
        self.meta = _as_json("meta", self.meta)
        self.policy_config = _as_json("policy_config", self.policy_config)

    def expand(self, num_envs: int, device: torch.device | str | None = None) -> TensorDict:
        """The state repeated over ``num_envs`` envs: TensorDict [num_envs], each env its own copy.

        Copies, not a stride-0 view, so an in-place write to one env never reaches the others.
        """
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise FastStateSnapshotError(f"num_envs={num_envs!r} is invalid: expected a positive integer")
        state = self.state if device is None else self.state.to(device)
        return state.expand(num_envs).clone()  # each field [num_envs, *shape], contiguous


# --- checks shared by construction, capture and loading ---------------------------------------------
def check_state_shapes(shapes: Mapping[str, tuple[int, ...]], expected: Mapping[str, tuple[int, ...]], *,
                       source: str) -> None:
    """Refuse missing or extra fields and any field whose shape differs from ``expected`` (field -> shape)."""
    missing = sorted(set(expected) - set(shapes))
    extra = sorted(set(shapes) - set(expected))
    if missing or extra:
        raise FastStateSnapshotError(
            f"{source} has fields {sorted(shapes)}: missing {missing}, unexpected {extra}; expected exactly "
            f"{sorted(expected)} (a fast state: pass td[{keys.NEXT_FAST_STATE!r}], not the whole tensordict)")
    for name in sorted(expected):
        if tuple(shapes[name]) != tuple(expected[name]):
            raise FastStateSnapshotError(f"{source}: field {name!r} has shape {tuple(shapes[name])}; "
                                         f"expected {tuple(expected[name])}")


def check_state_fields(fields: Mapping[str, Tensor], expected: Mapping[str, tuple[int, ...]], *, source: str) -> None:
    """:func:`check_state_shapes`, then refuse a dtype other than float32 and non-finite values.

    ``fields`` are one env's tensors (no batch dim); ``expected`` maps field -> shape.
    """
    check_state_shapes({name: tuple(value.shape) for name, value in fields.items()}, expected, source=source)
    for name in sorted(expected):
        value = fields[name]
        if value.dtype != torch.float32:
            raise FastStateSnapshotError(f"{source}: field {name!r} has dtype {value.dtype}; expected torch.float32 "
                                         "(the memory keeps its state in float32)")
        bad = int((~torch.isfinite(value)).sum())
        if bad:
            raise FastStateSnapshotError(f"{source}: field {name!r} holds {bad} non-finite value(s) of "
                                         f"{value.numel()}; expected a finite state (a diverged memory)")


def _fields(state: TensorDictBase) -> dict[str, Tensor]:
    """{field: tensor} of a fast state (``keys()``: iterating a TensorDict walks its batch dim)."""
    return {name: state.get(name) for name in state.keys()}  # noqa: SIM118


def memory_fingerprint(policy: RecastPolicy) -> str:
    """sha256 over the memory module's parameters and buffers (name, dtype, shape, bytes), sorted by name."""
    digest = hashlib.sha256()
    for name, value in sorted(policy.memory.state_dict().items()):
        value = value.detach().to("cpu").contiguous()
        digest.update(f"{name}|{value.dtype}|{tuple(value.shape)}|".encode())
        digest.update(value.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _require_state(policy: RecastPolicy, what: str) -> None:
    if not policy.memory.has_state:
        raise FastStateSnapshotError(
            f"{what}: the policy has memory_kind={policy.config.memory_kind!r} (Matched Base), which holds no "
            f"fast state; expected a policy with memory_kind in {STATEFUL_KINDS}")


def _as_json(name: str, value: Any) -> Any:
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise FastStateSnapshotError(f"{name} must be JSON (no NaN/inf) to go into a snapshot: {e}") from e


# --- capture ----------------------------------------------------------------------------------------
def snapshot_from_policy_state(state: TensorDictBase, policy: RecastPolicy, *, index: int | None = None,
                               meta: Mapping[str, Any] | None = None) -> FastStateSnapshot:
    """One env's fast state (e.g. ``rollout[..., -1]["next", "fast_state"]``) as a snapshot of ``policy``.

    ``state`` is unbatched or batched [B]; ``index`` picks the env and is required when B > 1.
    The values are copied to the CPU; the state must fit ``policy`` (fields, shapes, float32, finite).
    """
    _require_state(policy, "snapshot_from_policy_state")
    if not isinstance(state, TensorDictBase):
        raise FastStateSnapshotError(f"state is a {type(state).__name__}: expected a TensorDict (the fast state)")
    if state.batch_dims == 1:
        batch = state.batch_size[0]
        if index is None and batch != 1:
            raise FastStateSnapshotError(f"state holds {batch} envs: pass index=<env> (0 .. {batch - 1})")
        index = 0 if index is None else index
        if isinstance(index, bool) or not isinstance(index, int) or not -batch <= index < batch:
            raise FastStateSnapshotError(f"index={index!r} is invalid: expected an int in [0, {batch - 1}]")
        state = state[index]
    elif state.batch_dims == 0:
        if index is not None:
            raise FastStateSnapshotError(f"index={index!r} was given but the state is unbatched (one env)")
    else:
        raise FastStateSnapshotError(
            f"state has batch size {tuple(state.batch_size)}: expected [] or [B]; index the time dim first, "
            "e.g. rollout[..., -1]['next', 'fast_state']")
    fields = {name: value.detach().to("cpu").clone() for name, value in _fields(state).items()}
    check_state_fields(fields, policy.memory.state_shapes(), source="the given state")
    return FastStateSnapshot(
        state=TensorDict(fields, batch_size=[], device="cpu"),
        memory_kind=policy.config.memory_kind,
        state_shapes=policy.memory.state_shapes(),
        policy_config=policy.config.to_dict(),
        memory_fingerprint=memory_fingerprint(policy),
        meta=dict(meta or {}),
    )


# --- saving -----------------------------------------------------------------------------------------
def save_fast_state(path: str | os.PathLike, snapshot: FastStateSnapshot) -> Path:
    """Write ``snapshot`` as the directory ``path`` atomically (replacing one there); returns the path.

    A crash mid-write leaves the previous snapshot at ``path`` untouched and at most a ``.tmp-*``
    sibling, which the next save removes.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f".{path.name}.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)  # left by a save that crashed
    data = tensors_to_bytes({name: snapshot.state.get(name).contiguous() for name in keys.FAST_STATE_FIELDS})
    record = {
        "format": FORMAT,
        "version": VERSION,
        "memory_kind": snapshot.memory_kind,
        "state_shapes": {name: list(shape) for name, shape in snapshot.state_shapes.items()},
        "policy_config": snapshot.policy_config,
        "memory_fingerprint": snapshot.memory_fingerprint,
        "state_sha256": hashlib.sha256(data).hexdigest(),
        "meta": snapshot.meta,
    }
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        with open(tmp / STATE_FILE, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        write_text_atomic(tmp / RECORD, json.dumps(record, indent=1))
        fsync_path(tmp)
        replace_directory(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    logger.info("saved fast-state snapshot %s (%s memory)", path, snapshot.memory_kind)
    return path


# --- loading ----------------------------------------------------------------------------------------
def load_fast_state(path: str | os.PathLike, *, policy: RecastPolicy, strict_config: bool = True,
                    strict_weights: bool = True) -> FastStateSnapshot:
    """Read the snapshot at ``path`` and check that ``policy`` can import it.

    Refused, naming the field, the value found and the one expected: a policy without state, another
    memory kind, missing/extra fields, another shape, non-float32 or non-finite values, a damaged
    file, another format or version. ``strict_config`` (default) also refuses a snapshot written by
    a policy of another config; ``strict_weights`` (default) one written through other memory
    parameters (another checkpoint, or EMA vs raw weights): a state W only means something when read
    through the projections that wrote it. Pass False only to study such a transfer deliberately.
    """
    path = Path(path)
    _require_state(policy, f"load_fast_state({str(path)!r})")
    record = _read_record(path)
    if record["memory_kind"] != policy.config.memory_kind:
        raise FastStateSnapshotError(
            f"{path}: memory_kind is {record['memory_kind']!r}, this policy's is {policy.config.memory_kind!r}: "
            "a shared state (one W for all sites) and a layer-local one (one W per site) do not convert")
    expected = policy.memory.state_shapes()
    recorded = {name: tuple(shape) for name, shape in record["state_shapes"].items()}
    check_state_shapes(recorded, expected, source=f"{path} (the snapshot's state_shapes vs this policy's memory)")
    fields = _read_state(path, record["state_sha256"])
    check_state_fields(fields, expected, source=str(path / STATE_FILE))
    if strict_config:
        diffs = _config_differences("policy_config", record["policy_config"], _as_json("", policy.config.to_dict()))
        if diffs:
            raise FastStateSnapshotError(
                f"{path} was written by a policy of another config: " + "; ".join(diffs[:8])
                + " (load_fast_state(..., strict_config=False) to import it anyway)")
    if strict_weights:
        current = memory_fingerprint(policy)
        if record["memory_fingerprint"] != current:
            raise FastStateSnapshotError(
                f"{path}: memory_fingerprint is {record['memory_fingerprint'][:16]}..., this policy's is "
                f"{current[:16]}...: the state was written through other memory parameters (another checkpoint, "
                "or EMA vs raw weights); load_fast_state(..., strict_weights=False) to import it anyway")
    return FastStateSnapshot(state=TensorDict(fields, batch_size=[], device="cpu"), memory_kind=record["memory_kind"],
                             state_shapes=recorded, policy_config=record["policy_config"],
                             memory_fingerprint=record["memory_fingerprint"], meta=record["meta"])


def _read_record(path: Path) -> dict[str, Any]:
    if not path.is_dir():
        raise FastStateSnapshotError(f"{path} is not a fast-state snapshot directory (it does not exist or is a file)")
    file = path / RECORD
    if not file.is_file():
        raise FastStateSnapshotError(f"{file} is missing: {path} is not a complete snapshot")
    record = read_json_record(file, record_format=FORMAT, version=VERSION, error=FastStateSnapshotError,
                              what="the snapshot record")
    missing = [name for name in _RECORD_ENTRIES if name not in record]
    if missing:
        raise FastStateSnapshotError(f"{file}: entries {missing} are missing; expected all of {list(_RECORD_ENTRIES)}")
    _check_record_types(file, record)
    return record


def _is_sha256(value: Any) -> bool:
    return isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value)


def _is_shape_table(value: Any) -> bool:
    return isinstance(value, dict) and all(
        isinstance(shape, list) and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
        for shape in value.values())


#: record entry -> (check, the expected form named in the message)
_RECORD_TYPES: dict[str, tuple[Any, str]] = {
    "memory_kind": (lambda v: isinstance(v, str), f"a str, one of {list(STATEFUL_KINDS)}"),
    "state_shapes": (_is_shape_table, "a dict {field: [int, ...]}"),
    "policy_config": (lambda v: isinstance(v, dict), "a dict (PolicyConfig.to_dict())"),
    "memory_fingerprint": (_is_sha256, "a sha256 hex digest (64 lowercase hex characters)"),
    "state_sha256": (_is_sha256, "a sha256 hex digest (64 lowercase hex characters)"),
    "meta": (lambda v: isinstance(v, dict), "a dict (free JSON)"),
}


def _check_record_types(file: Path, record: Mapping[str, Any]) -> None:
    """Refuse record entries of the wrong type (an edited record), naming the entry, its value and the form."""
    for name, (ok, expected) in _RECORD_TYPES.items():
        if not ok(record[name]):
            raise FastStateSnapshotError(
                f"{file}: {name}={record[name]!r} is invalid ({type(record[name]).__name__}): expected {expected}")


def _read_state(path: Path, sha256: str) -> dict[str, Tensor]:
    file = path / STATE_FILE
    if not file.is_file():
        raise FastStateSnapshotError(f"{file} is missing from the snapshot")
    data = file.read_bytes()
    found = hashlib.sha256(data).hexdigest()
    if found != sha256:
        raise FastStateSnapshotError(f"{file} is damaged (truncated or modified): its sha256 is {found[:16]}..., "
                                     f"the record expects {sha256[:16]}... ({len(data)} bytes read)")
    try:
        return dict(load_tensors(data))
    except (SafetensorError, ValueError) as e:
        raise FastStateSnapshotError(f"{file} cannot be read as safetensors: {e}") from e


def _config_differences(prefix: str, saved: Any, current: Any) -> list[str]:
    return json_differences(prefix, saved, current, saved_label="snapshot", current_label="policy")
