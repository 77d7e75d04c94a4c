"""Demonstration data: the on-disk demo store, [B, T] windows, statistics and imports."""

from recast_rl.data.chunks import action_chunks
from recast_rl.data.demo_store import (
    DemoStore,
    EpisodeInfo,
    EpisodeSplit,
    InstructionText,
    StoreCorruptedError,
    StoreMismatchError,
    StoreNotFoundError,
    TaskInfo,
)
from recast_rl.data.schema import FieldSpec, SchemaError, make_schema, schema_from_episode
from recast_rl.data.stats import normalization_stats
from recast_rl.data.windows import EpisodeWindowSampler

__all__ = [
    "DemoStore",
    "EpisodeInfo",
    "EpisodeSplit",
    "EpisodeWindowSampler",
    "FieldSpec",
    "InstructionText",
    "SchemaError",
    "StoreCorruptedError",
    "StoreMismatchError",
    "StoreNotFoundError",
    "TaskInfo",
    "action_chunks",
    "make_schema",
    "normalization_stats",
    "schema_from_episode",
]
