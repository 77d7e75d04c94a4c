"""Normalisation statistics of a demo store's low-dimensional fields."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey, unravel_key

from recast_rl import keys
from recast_rl.data.demo_store import DemoStore, EpisodeInfo, StoreCorruptedError
from recast_rl.data.schema import key_str

DEFAULT_STAT_KEYS: tuple[NestedKey, ...] = (keys.PROPRIO, keys.TASK_STATE, keys.ACTION)


def normalization_stats(
    store: DemoStore,
    fields: Sequence[NestedKey] = DEFAULT_STAT_KEYS,
    *,
    episodes: Sequence[int] | torch.Tensor | None = None,
    rows_per_read: int = 65536,
) -> TensorDict:
    """Per-dimension ``mean``, ``std`` (population), ``min``, ``max`` of float fields over frames.

    Args:
        fields: float fields of the store (default: proprio, task_state, action; those the store
            lacks raise). Action statistics are over per-step actions, which are also the entries
            of the action chunks (padded chunk entries are not data and are not counted).
        episodes: count only these episodes (pass the training split, never the validation one).
        rows_per_read: frames read from disk at a time (accumulation is in float64).

    Returns:
        ``TensorDict({<field>: TensorDict(mean, std, min, max: float32 [*shape], count: int64 [])})``.
        ``std`` is returned as computed (0 for a constant dim): the normaliser chooses its epsilon.
    """
    stored = {s.key: s for s in store.schema}
    fields = [unravel_key(k) for k in fields]
    for k in fields:
        if k not in stored:
            raise KeyError(f"field {key_str(k)} is not in the store; recorded fields: {sorted(map(key_str, stored))}")
        if not stored[k].dtype.is_floating_point:
            raise ValueError(f"field {key_str(k)}: statistics need a float field, got {stored[k].dtype}")
    eps = store.episodes()
    if episodes is None:
        selected = eps
    else:
        ids = torch.as_tensor(episodes, dtype=torch.int64).unique().tolist()
        if ids and not (ids[0] >= 0 and ids[-1] < len(eps)):
            raise IndexError(f"episodes {ids[0]}..{ids[-1]} out of range: the store holds {len(eps)}")
        selected = [eps[i] for i in ids]
    if not selected:
        raise ValueError("no frames to compute statistics from (empty store or episode selection)")
    # every float field of the selected episodes must be finite, not only those asked for: a NaN in any
    # observation would otherwise surface only as a diverged memory at validation
    checked = [*fields, *(k for k in [*stored, keys.ACTION_CHUNK] if k not in fields and
                          (k == keys.ACTION_CHUNK or stored[k].dtype.is_floating_point))]
    frames = store.frames(checked)
    acc = {k: _Moments(stored[k].shape) for k in fields}
    for e in selected:  # episodes are contiguous rows; read them in bounded pieces
        for lo in range(e.start, e.start + e.length, rows_per_read):
            hi = min(lo + rows_per_read, e.start + e.length)
            piece = frames[lo:hi]
            for k in checked:
                _require_finite(piece.get(k), k, e, lo, store)
            for k in fields:
                acc[k].add(piece.get(k).to(torch.float64))
    return TensorDict({k: acc[k].result() for k in fields}, batch_size=[])


def _require_finite(values: torch.Tensor, key: NestedKey, episode: EpisodeInfo, first_row: int,
                    store: DemoStore) -> None:
    """Raise :class:`StoreCorruptedError` naming the field, the episode, the frame and the bad value."""
    bad = ~torch.isfinite(values)
    if not bool(bad.any()):
        return
    row = int(bad.reshape(values.shape[0], -1).any(1).nonzero()[0])
    raise StoreCorruptedError(
        f"field {key_str(key)} of {store.path} holds {int(bad.sum())} non-finite values in episode {episode.episode}, "
        f"the first at frame {first_row + row - episode.start} (row {first_row + row}; e.g. {values[bad][0].item()}); "
        "expected finite values: the store's data is damaged (statistics and training would be NaN); "
        "re-collect or re-import the episode"
    )


class _Moments:
    def __init__(self, shape: tuple[int, ...]):
        self.count = 0
        self.sum = torch.zeros(shape, dtype=torch.float64)
        self.sumsq = torch.zeros(shape, dtype=torch.float64)
        self.min = torch.full(shape, float("inf"), dtype=torch.float64)
        self.max = torch.full(shape, float("-inf"), dtype=torch.float64)

    def add(self, x: torch.Tensor) -> None:  # x [N, *shape]
        self.count += x.shape[0]
        self.sum += x.sum(0)
        self.sumsq += (x * x).sum(0)
        self.min = torch.minimum(self.min, x.amin(0))
        self.max = torch.maximum(self.max, x.amax(0))

    def result(self) -> TensorDict:
        mean = self.sum / self.count
        var = (self.sumsq / self.count - mean * mean).clamp_min(0.0)
        return TensorDict(
            mean=mean.float(),
            std=var.sqrt().float(),
            min=self.min.float(),
            max=self.max.float(),
            count=torch.tensor(self.count),
            batch_size=[],
        )
