"""The demo store's schema: which fields a frame holds, with their per-frame shapes and dtypes.

A schema has two parts:

- the *recorded* fields the caller supplies per frame (observations under the keys of
  :mod:`recast_rl.keys` and the per-step ``action`` ``[d_a]``), declared when the store is created;
- the *built-in* fields the store computes when an episode is written (episode and task ids,
  frame index, ``is_init``, instruction id, success, and the action chunks of chunk size H).

Keys are :class:`~tensordict.utils.NestedKey`; on disk they are written as lists of strings.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key

from recast_rl import keys

_DTYPES: dict[str, torch.dtype] = {
    "bool": torch.bool,
    "uint8": torch.uint8,
    "int8": torch.int8,
    "int16": torch.int16,
    "int32": torch.int32,
    "int64": torch.int64,
    "float16": torch.float16,
    "bfloat16": torch.bfloat16,
    "float32": torch.float32,
    "float64": torch.float64,
}
_DTYPE_NAMES = {v: k for k, v in _DTYPES.items()}


class SchemaError(ValueError):
    """Data or a store does not match the schema it is checked against."""


def dtype_name(dtype: torch.dtype) -> str:
    if dtype not in _DTYPE_NAMES:
        raise SchemaError(f"dtype {dtype} cannot be stored; storable dtypes: {sorted(_DTYPES)}")
    return _DTYPE_NAMES[dtype]


def dtype_from_name(name: str) -> torch.dtype:
    if name not in _DTYPES:
        raise SchemaError(f"unknown dtype name {name!r}; expected one of {sorted(_DTYPES)}")
    return _DTYPES[name]


def key_str(key: NestedKey) -> str:
    """Human-readable form of a key, ``images/base`` for ``("images", "base")``."""
    key = unravel_key(key)
    return "/".join(key) if isinstance(key, tuple) else key


@dataclass(frozen=True)
class FieldSpec:
    """One per-frame field: ``key`` with per-frame ``shape`` (no leading time dim) and ``dtype``."""

    key: NestedKey
    shape: tuple[int, ...]
    dtype: torch.dtype

    def __post_init__(self) -> None:
        object.__setattr__(self, "key", unravel_key(self.key))
        object.__setattr__(self, "shape", tuple(int(s) for s in self.shape))
        if any(s <= 0 for s in self.shape):
            raise SchemaError(f"field {key_str(self.key)}: shape {self.shape} has a non-positive dim")
        dtype_name(self.dtype)  # raises on unstorable dtypes

    @property
    def row_bytes(self) -> int:
        numel = 1
        for s in self.shape:
            numel *= s
        return numel * torch.empty((), dtype=self.dtype).element_size()

    def to_json(self) -> dict:
        key = self.key if isinstance(self.key, tuple) else (self.key,)
        return {"key": list(key), "shape": list(self.shape), "dtype": dtype_name(self.dtype)}

    @classmethod
    def from_json(cls, d: Mapping) -> FieldSpec:
        key = tuple(d["key"])
        return cls(key[0] if len(key) == 1 else key, tuple(d["shape"]), dtype_from_name(d["dtype"]))

    def describe(self) -> str:
        return f"{list(self.shape)} {dtype_name(self.dtype)}"


#: Fields the store computes per frame; they must not appear among the recorded fields.
BUILTIN_KEYS: tuple[NestedKey, ...] = (
    keys.TASK_ID,
    keys.EPISODE,
    keys.FRAME_INDEX,
    keys.IS_INIT,
    keys.INSTRUCTION_ID,
    keys.EPISODE_SUCCESS,
    keys.ACTION_CHUNK,
    keys.ACTION_CHUNK_MASK,
)


def builtin_fields(chunk_size: int, action: FieldSpec) -> tuple[FieldSpec, ...]:
    """The built-in per-frame fields of a store with chunk size H and the given action field."""
    (action_dim,) = action.shape
    return (
        FieldSpec(keys.TASK_ID, (), torch.int64),
        FieldSpec(keys.EPISODE, (), torch.int64),
        FieldSpec(keys.FRAME_INDEX, (), torch.int64),
        FieldSpec(keys.IS_INIT, (1,), torch.bool),
        FieldSpec(keys.INSTRUCTION_ID, (), torch.int64),
        FieldSpec(keys.EPISODE_SUCCESS, (), torch.bool),
        FieldSpec(keys.ACTION_CHUNK, (chunk_size, action_dim), action.dtype),
        FieldSpec(keys.ACTION_CHUNK_MASK, (chunk_size,), torch.bool),
    )


def make_schema(
    fields: Mapping[NestedKey, tuple[Iterable[int], torch.dtype]] | Iterable[FieldSpec],
) -> tuple[FieldSpec, ...]:
    """Recorded fields from ``{key: (shape, dtype)}`` or FieldSpecs, checked and sorted by key.

    ``action`` must be present with shape ``[d_a]``; built-in keys and the text ``instruction``
    must not be (the store computes the former and keeps text in its instruction table).
    """
    if isinstance(fields, Mapping):
        specs = [FieldSpec(k, tuple(shape), dtype) for k, (shape, dtype) in fields.items()]
    else:
        specs = list(fields)
    seen: set = set()
    for spec in specs:
        if spec.key in seen:
            raise SchemaError(f"field {key_str(spec.key)} is declared twice")
        seen.add(spec.key)
        if spec.key in BUILTIN_KEYS:
            raise SchemaError(f"field {key_str(spec.key)} is computed by the store; remove it from the recorded fields")
        if spec.key == keys.INSTRUCTION:
            raise SchemaError("field instruction is text: pass it to add_episode(instruction=...), not in the schema")
    if keys.ACTION not in seen:
        raise SchemaError(f"the schema needs an 'action' field [d_a]; got fields {sorted(map(key_str, seen))}")
    action = next(s for s in specs if s.key == keys.ACTION)
    if len(action.shape) != 1 or not action.dtype.is_floating_point:
        raise SchemaError(f"field action: expected a per-step float action of shape [d_a], got {action.describe()}")
    return tuple(sorted(specs, key=lambda s: key_str(s.key)))


def schema_from_episode(episode: TensorDictBase) -> tuple[FieldSpec, ...]:
    """Recorded fields inferred from one episode TensorDict ``[T]`` (every tensor leaf but the built-ins)."""
    if episode.batch_dims != 1:
        raise SchemaError(f"an episode is a TensorDict [T]; got batch_size {list(episode.batch_size)}")
    specs = []
    for key, value in episode.items(include_nested=True, leaves_only=True):
        key = unravel_key(key)
        if key in BUILTIN_KEYS or key == keys.INSTRUCTION or not isinstance(value, torch.Tensor):
            continue
        specs.append(FieldSpec(key, tuple(value.shape[1:]), value.dtype))
    return make_schema(specs)


def diff_schemas(stored: Iterable[FieldSpec], other: Iterable[FieldSpec]) -> list[str]:
    """Differences between two recorded-field schemas, one readable line each (empty if equal)."""
    a = {s.key: s for s in stored}
    b = {s.key: s for s in other}
    lines = []
    for k in sorted(set(a) | set(b), key=key_str):
        if k not in b:
            lines.append(f"field {key_str(k)}: in the store ({a[k].describe()}), missing from the given schema")
        elif k not in a:
            lines.append(f"field {key_str(k)}: in the given schema ({b[k].describe()}), not in the store")
        elif a[k] != b[k]:
            lines.append(f"field {key_str(k)}: store has {a[k].describe()}, given {b[k].describe()}")
    return lines


def check_episode(episode: TensorDictBase, schema: Iterable[FieldSpec]) -> int:
    """Check that an episode ``[T]`` holds exactly the recorded fields; returns T.

    Extra tensor keys are an error, not silently dropped; built-in keys and ``instruction`` are
    ignored only when they are absent or non-tensor (the store computes them).
    """
    if episode.batch_dims != 1:
        raise SchemaError(f"an episode is a TensorDict [T]; got batch_size {list(episode.batch_size)}")
    length = episode.batch_size[0]
    if length == 0:
        raise SchemaError("an episode needs at least one frame; got T=0")
    expected = {s.key: s for s in schema}
    got = {
        unravel_key(k): v
        for k, v in episode.items(include_nested=True, leaves_only=True)
        if isinstance(v, torch.Tensor)
    }
    extra = sorted((key_str(k) for k in got if k not in expected and k not in BUILTIN_KEYS), key=str)
    missing = sorted(key_str(k) for k in expected if k not in got)
    if missing or extra:
        raise SchemaError(
            f"episode fields do not match the store's schema: missing {missing}, unexpected {extra}; "
            f"expected {sorted(key_str(k) for k in expected)}"
        )
    builtin_given = sorted(key_str(k) for k in got if k in BUILTIN_KEYS)
    if builtin_given:
        raise SchemaError(f"episode carries fields the store computes: {builtin_given}; remove them")
    for key, spec in expected.items():
        value = got[key]
        if tuple(value.shape[1:]) != spec.shape or value.dtype != spec.dtype:
            raise SchemaError(
                f"field {key_str(key)}: received {list(value.shape[1:])} {value.dtype} per frame, "
                f"expected {spec.describe()}"
            )
        if value.dtype.is_floating_point and not torch.isfinite(value).all():
            frame = int((~torch.isfinite(value)).reshape(length, -1).any(1).nonzero()[0])
            raise SchemaError(f"field {key_str(key)}: non-finite value at frame {frame} of {length}")
    return length
