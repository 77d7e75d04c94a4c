"""Strided windows of T frames from one episode: the trainer's [B, T] batches."""

from __future__ import annotations

import json
from collections.abc import Hashable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

from recast_rl import keys

ANCHORS = ("random", "start", "call")


class EpisodeWindowSampler(Sampler):
    """Samples ``[B, T]`` index windows, each inside one episode, frames ``stride`` env steps apart.

    TorchRL's ``SliceSampler(traj_key="episode", slice_len=T, init_key=None,
    output_layout="batch_time")`` gives the same windows for ``stride=1``; this sampler adds

    - ``stride`` s: window frames ``t, t + s, ..., t + (T - 1) s`` (a span of ``(T - 1) s + 1`` steps;
      ``s = H`` puts frames one policy call apart, as at deployment);
    - ``anchor``: ``"random"`` (any start whose span fits), ``"start"`` (t = 0, the episode start) or
      ``"call"`` (any start t = k·stride whose span fits: with ``stride = H`` every frame is a frame the
      policy is called at, a decision frame, as at deployment);
    - ``episodes``: sample only those episode ids (a train or validation split);
    - windows drawn uniformly over all valid (episode, start) pairs, so every frame of a long
      episode weighs as much as a frame of a short one (``SliceSampler`` picks an episode first);
    - ``balance_by`` (episode id -> group, e.g. its task): every group gets the same share of the
      windows, uniform over (episode, start) pairs inside a group. Without it a task of short
      episodes (PushCube, ~11 frames) next to long ones (the button tasks, ~100) gets ~2% of them.

    Stored ``is_init`` is never modified (``init_key=None``): only a window anchored at the
    episode start has ``is_init`` at its first frame. With ``strict_length=True`` episodes shorter
    than the span are skipped; with ``False`` they give one window from their start whose positions
    past the episode end repeat its last sampled frame and are False in ``("collector", "mask")``.
    The mask ``[B, T]`` is always written (all True when strict).

    Episode boundaries are read from ``traj_key`` once per storage length (a store's episodes are
    contiguous rows; a non-contiguous id raises).
    """

    requires_shared_state = False

    def __init__(
        self,
        window: int,
        *,
        stride: int = 1,
        anchor: str = "random",
        strict_length: bool = True,
        episodes: Sequence[int] | torch.Tensor | None = None,
        traj_key: NestedKey = keys.EPISODE,
        generator: torch.Generator | None = None,
        balance_by: Mapping[int, Hashable] | None = None,
    ):
        if window < 1:
            raise ValueError(f"window (T) must be >= 1, got {window}")
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        if anchor not in ANCHORS:
            raise ValueError(f"anchor must be one of {ANCHORS}, got {anchor!r}")
        self.window = window
        self.stride = stride
        self.anchor = anchor
        self.strict_length = strict_length
        self.episodes = None if episodes is None else torch.as_tensor(episodes, dtype=torch.int64).unique()
        if self.episodes is not None and self.episodes.numel() == 0:
            raise ValueError("episodes: an empty selection leaves nothing to sample")
        self.traj_key = traj_key
        self._generator = generator
        self.balance_by = None if balance_by is None else {int(k): v for k, v in balance_by.items()}
        self._cache: dict[str, Any] = {}

    @property
    def span(self) -> int:
        """Env steps covered by a full window: ``(T - 1) * stride + 1``."""
        return (self.window - 1) * self.stride + 1

    def _runs(self, storage: Storage) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Start row, length and number of window starts of every sampleable episode."""
        n = len(storage)
        if self._cache.get("len") == n:
            return self._cache["runs"]
        ids = storage[:n].get(self.traj_key)  # [n]
        run_ids, lengths = torch.unique_consecutive(ids, return_counts=True)
        if run_ids.unique().numel() != run_ids.numel():
            raise ValueError(
                f"{self.traj_key!r}: an episode id occurs in non-contiguous rows; "
                "windows need each episode's frames to be consecutive rows"
            )
        starts = torch.cumsum(lengths, 0) - lengths
        if self.episodes is not None:
            keep = torch.isin(run_ids, self.episodes)
            missing = self.episodes[~torch.isin(self.episodes, run_ids)]
            if missing.numel():
                raise ValueError(
                    f"episodes {missing[:8].tolist()} are not in the storage "
                    f"(ids range {int(run_ids.min())}..{int(run_ids.max())})"
                )
            run_ids, starts, lengths = run_ids[keep], starts[keep], lengths[keep]
        fits = lengths >= self.span
        if self.strict_length:
            if not fits.any():
                raise ValueError(
                    f"no episode has the {self.span} frames a window of T={self.window} with stride "
                    f"{self.stride} spans (episode lengths {int(lengths.min())}..{int(lengths.max())}); "
                    "use a shorter window/stride or strict_length=False"
                )
            run_ids, starts, lengths = run_ids[fits], starts[fits], lengths[fits]
        # windows per episode: one from its start, or one per start whose span fits (>= 1 if short)
        if self.anchor == "start":
            num_starts = torch.ones_like(lengths)
        elif self.anchor == "call":
            num_starts = ((lengths - self.span) // self.stride + 1).clamp_min(1)
        else:
            num_starts = (lengths - self.span + 1).clamp_min(1)
        runs = (starts, lengths, num_starts)
        self._cache = {"len": n, "runs": runs, "run_weights": self._run_weights(run_ids, num_starts)}
        return runs

    def _run_weights(self, run_ids: torch.Tensor, num_starts: torch.Tensor) -> torch.Tensor | None:
        """Probability of drawing each episode when balancing groups: share 1/G per group, split over
        its episodes in proportion to their window starts. ``None`` without ``balance_by``."""
        if self.balance_by is None:
            return None
        missing = [int(e) for e in run_ids if int(e) not in self.balance_by]
        if missing:
            raise ValueError(f"balance_by has no group for episodes {missing[:8]}: map every sampled episode")
        groups = [self.balance_by[int(e)] for e in run_ids]
        per_group: dict[Hashable, int] = {}
        for g, k in zip(groups, num_starts.tolist(), strict=True):
            per_group[g] = per_group.get(g, 0) + k
        share = torch.tensor([1.0 / (len(per_group) * per_group[g]) for g in groups], dtype=torch.float64)
        return share * num_starts.double()  # [E], sums to 1

    def _sampleable_count(self, storage: Storage, batch_size: int) -> int:
        if len(storage) == 0:
            return 0
        return int(self._runs(storage)[2].sum())

    def sample(self, storage: Storage, batch_size: int) -> tuple[tuple[torch.Tensor], dict]:
        if batch_size % self.window:
            raise ValueError(
                f"batch_size {batch_size} is not a multiple of the window T={self.window}: "
                "pass batch_size = B * T to the replay buffer (DemoStore.window_sampler does)"
            )
        num_windows = batch_size // self.window
        starts, lengths, num_starts = self._runs(storage)
        gen = self._generator if self._generator is not None else self._rng
        run_weights = self._cache["run_weights"]
        if run_weights is None:  # uniform over (episode, start) pairs
            cum = torch.cumsum(num_starts, 0)  # [E]
            draw = torch.randint(int(cum[-1]), (num_windows,), generator=gen)  # [B]
            run = torch.searchsorted(cum, draw, right=True)  # [B]
            offset = draw - (cum[run] - num_starts[run])  # [B] first frame within the episode
        else:  # a group first (equal shares), then uniform over its (episode, start) pairs
            run = torch.multinomial(run_weights, num_windows, replacement=True, generator=gen)  # [B]
            offset = (torch.rand(num_windows, generator=gen, dtype=torch.float64) * num_starts[run]).long()  # [B]
        if self.anchor == "call":
            offset = offset * self.stride  # the k-th call's frame
        steps = offset.unsqueeze(1) + torch.arange(self.window) * self.stride  # [B, T]
        length = lengths[run].unsqueeze(1)  # [B, 1]
        valid = steps < length  # [B, T]
        last = offset.unsqueeze(1) + ((length - 1 - offset.unsqueeze(1)) // self.stride) * self.stride
        steps = torch.where(valid, steps, last)  # padded positions repeat the last real frame
        index = starts[run].unsqueeze(1) + steps  # [B, T] storage rows
        return (index,), {keys.WINDOW_MASK: valid}

    # --- Sampler bookkeeping: the sampler holds configuration only --------------------------
    def _config(self) -> dict:
        return {
            "window": self.window,
            "stride": self.stride,
            "anchor": self.anchor,
            "strict_length": self.strict_length,
            "episodes": None if self.episodes is None else self.episodes.tolist(),
            "balance_by": None if self.balance_by is None else {str(k): str(v) for k, v in self.balance_by.items()},
        }

    def state_dict(self) -> dict[str, Any]:
        return self._config()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if state_dict != self._config():
            raise ValueError(f"sampler state {state_dict} differs from this sampler's {self._config()}")

    def _empty(self) -> None:
        self._cache = {}

    def dumps(self, path: str | Path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        (path / "sampler_metadata.json").write_text(json.dumps(self._config()))

    def loads(self, path: str | Path) -> None:
        self.load_state_dict(json.loads((Path(path) / "sampler_metadata.json").read_text()))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._config()})"
