"""From a demo store to a policy ready to train: sizes, tasks, normalisation, data windows."""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.utils import unravel_key
from torchrl.data import TensorDictReplayBuffer

from recast_rl import keys
from recast_rl.core.validation import require
from recast_rl.data import DemoStore, normalization_stats
from recast_rl.data.demo_store import METADATA
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class StoreSizes:
    """Observation and action sizes a policy must have to train on a store."""

    action_dim: int
    chunk_size: int
    cameras: tuple[str, ...]
    image_size: tuple[int, int]
    proprio_dim: int
    task_state_dim: int


def store_sizes(store: DemoStore) -> StoreSizes:
    """Read the sizes from the store's schema (cameras in sorted order, as ``RecastPolicy.from_env``)."""
    fields = {s.key: s for s in store.schema}
    cameras = tuple(sorted(k[1] for k in fields if isinstance(k, tuple) and k[0] == keys.IMAGES))
    image_size = tuple(fields[keys.camera_key(cameras[0])].shape[-2:]) if cameras else (64, 64)
    for c in cameras:
        if tuple(fields[keys.camera_key(c)].shape[-2:]) != image_size:
            raise ValueError(f"camera {c!r} has size {fields[keys.camera_key(c)].shape[-2:]}, camera "
                             f"{cameras[0]!r} {image_size}: the encoder expects one image size")
    return StoreSizes(
        action_dim=fields[keys.ACTION].shape[0],
        chunk_size=store.chunk_size,
        cameras=cameras,
        image_size=image_size,
        proprio_dim=fields[keys.PROPRIO].shape[0] if keys.PROPRIO in fields else 0,
        task_state_dim=fields[keys.TASK_STATE].shape[0] if keys.TASK_STATE in fields else 0,
    )


def policy_for_store(store: DemoStore, preset: str, memory: str, *, chunk_size: int | None = None,
                     encoder: Mapping[str, Any] | None = None, **overrides: Any) -> RecastPolicy:
    """A fresh policy sized from the store's schema, with the encoder ``encoder`` chooses
    (``RecastPolicy.from_preset``); ``chunk_size`` (H) must equal the store's.

    ``chunk_size=None`` takes the store's H (the preset's own is not used: a store holds one H).
    """
    sizes = store_sizes(store)
    if chunk_size is not None and chunk_size != sizes.chunk_size:
        raise ValueError(
            f"chunk_size={chunk_size} differs from the demo store's H={sizes.chunk_size} ({store.path}): the "
            f"store's action chunks hold {sizes.chunk_size} actions; pass chunk_size={sizes.chunk_size} (or null), "
            "or collect a store with the H you want")
    if "chunk_size" in overrides:
        raise ValueError("pass chunk_size as its own argument, not in overrides")
    return RecastPolicy.from_preset(preset, memory, action_dim=sizes.action_dim, cameras=sizes.cameras,
                                    image_size=sizes.image_size, proprio_dim=sizes.proprio_dim,
                                    task_state_dim=sizes.task_state_dim, encoder=encoder, chunk_size=sizes.chunk_size,
                                    **overrides)


def resolve_tasks(store: DemoStore, tasks: Mapping[str, str] | None) -> dict[str, dict[str, Any]]:
    """``{task name: {"task_id": store id, "group": group}}`` of the configured tasks (all if None).

    Raises ``ValueError`` naming tasks the store does not hold.
    """
    stored = {t.name: t for t in store.tasks}
    if not stored:
        raise ValueError(f"the demo store {store.path} holds no episodes")
    if tasks is None:
        tasks = {name: name for name in stored}
    if not tasks:
        raise ValueError("tasks={} selects nothing: name at least one task (or null for all)")
    missing = sorted(set(tasks) - set(stored))
    if missing:
        raise ValueError(f"tasks {missing} are not in the demo store {store.path}; it holds {sorted(stored)}")
    return {name: {"task_id": stored[name].task_id, "group": str(group)} for name, group in tasks.items()}


def task_episodes(store: DemoStore, task_map: Mapping[str, Mapping[str, Any]], ids: torch.Tensor) -> torch.Tensor:
    """The episodes among ``ids`` whose task is in ``task_map`` (int64 [E])."""
    wanted = {int(t["task_id"]) for t in task_map.values()}
    task_of = torch.tensor([e.task_id for e in store.episodes()], dtype=torch.int64)  # [num_episodes]
    keep = torch.isin(task_of[ids], torch.tensor(sorted(wanted), dtype=torch.int64))
    return ids[keep]


def check_window_fits(store: DemoStore, episodes: torch.Tensor, window: int, stride: int, *,
                      strict_length: bool, name: str = "recipe.window") -> None:
    """Refuse a window ``T`` longer than any episode of ``episodes`` can be, in positions ``stride`` apart.

    An episode of L frames holds ``(L - 1) // stride + 1`` window positions (policy calls when the stride
    is H). With ``strict_length`` only stored episodes that fit are sampled, so T must fit the longest
    stored one; without it shorter episodes are padded (the memory recipe), so T must fit the longest
    episode the tasks' env allows (``max_episode_steps`` of the store's task info; the longest stored
    episode where the info does not say), and a T past the longest stored episode is logged."""
    wanted = set(episodes.tolist())
    stored = [e for e in store.episodes() if e.episode in wanted]
    if not stored:
        return
    longest = max(e.length for e in stored)
    positions = (longest - 1) // stride + 1
    what = f"the longest of the {len(stored)} episodes holds {longest} frames, {positions} positions at stride {stride}"
    if not strict_length:
        limits = {t.task_id: t.info.get("max_episode_steps") for t in store.tasks}
        steps = [limits.get(e.task_id) for e in stored]
        if all(isinstance(s, int) and s >= longest for s in steps):
            limit = (max(steps) - 1) // stride + 1
            if window > positions and window <= limit:
                logger.warning("%s=%d: %s; longer windows are padded (masked)", name, window, what)
            positions = limit
            what = (f"the tasks' episode limit max_episode_steps={max(steps)} gives {limit} positions at stride "
                    f"{stride} ({what})")
    require(window <= positions, name, window, f"at most {positions}: {what}; a longer window is never filled")


def install_normalization(policy: RecastPolicy, store: DemoStore, episodes: torch.Tensor) -> dict[str, Any]:
    """Compute statistics on ``episodes`` (the train split) and store them in the policy's normaliser."""
    fields = list(policy.normalizer.dims)
    stats = normalization_stats(store, fields, episodes=episodes)
    for name in fields:
        policy.normalizer.set_statistics(name, stats[name, "mean"], stats[name, "std"])
    return {name: {"frames": int(stats[name, "count"])} for name in fields}


def store_fingerprint(store: DemoStore) -> dict[str, Any]:
    """Identifies the data a run trained on: path, counts and the sha256 of the commit record."""
    digest = hashlib.sha256((store.path / METADATA).read_bytes()).hexdigest()
    return {"path": str(store.path), "num_episodes": store.num_episodes, "num_rows": store.num_rows,
            "chunk_size": store.chunk_size, "metadata_sha256": digest}


def observation_fields(policy: RecastPolicy) -> list:
    """Store fields a training window needs (images only of the policy's cameras)."""
    fields = [keys.camera_key(c) for c in policy.encoder.cameras]
    fields += [keys.PROPRIO] if policy.encoder.proprio_dim else []
    fields += [keys.TASK_STATE] if policy.encoder.task_state_dim else []
    return [*fields, keys.ACTION_CHUNK, keys.ACTION_CHUNK_MASK, keys.IS_INIT, keys.TASK_ID]


def window_data(store: DemoStore, policy: RecastPolicy, *, window: int, batch_size: int, stride: int,
                anchor: str, strict_length: bool, episodes: torch.Tensor, generator: torch.Generator,
                balance_by: Mapping[int, str] | None = None, labels: Sequence = ()) -> TensorDictReplayBuffer:
    """The store's [B, T] window buffer over ``episodes``, drawing with ``generator``; ``balance_by``
    (episode -> group, :func:`episode_groups`) gives every group the same share of windows; ``labels``: store
    fields a loss reads beside the policy's inputs (e.g. the next-press loss's progress)."""
    stored = {unravel_key(spec.key) for spec in store.schema}
    missing = [k for k in labels if unravel_key(k) not in stored]
    if missing:
        raise KeyError(f"the demo store {store.path} has no {missing} (the training loss's labels): collect it "
                       "again with recipes/collect_demos.py, which stores them for the tasks that publish them")
    return store.window_sampler(window, batch_size, stride=stride, anchor=anchor, strict_length=strict_length,
                                episodes=episodes, fields=[*observation_fields(policy), *labels], generator=generator,
                                balance_by=balance_by)


BALANCE_MODES: tuple[str, ...] = ("none", "task", "group")


def episode_groups(store: DemoStore, task_map: Mapping[str, Mapping[str, Any]], balance: str) -> dict[int, str] | None:
    """``{episode: key}`` for ``balance="task"`` (the task's name) or ``"group"`` (its group in
    ``task_map``); ``None`` for ``"none"`` (windows uniform over all frames)."""
    if balance not in BALANCE_MODES:
        raise ValueError(f"balance={balance!r} is unknown: expected one of {BALANCE_MODES}")
    if balance == "none":
        return None
    by_id = {int(t["task_id"]): (name if balance == "task" else str(t["group"])) for name, t in task_map.items()}
    return {episode: by_id[task] for episode, task in store.episode_tasks().items() if task in by_id}


def freeze_unused_parameters(policy: RecastPolicy, loss_module: torch.nn.Module, windows) -> list[str]:
    """Freeze (``requires_grad=False``) the parameters one loss backward leaves without a gradient.

    They are unused by construction (e.g. the image stem of a state-only policy); DDP refuses
    parameters that never receive a gradient, and AdamW would skip them anyway. Returns their names.
    """
    policy.zero_grad(set_to_none=True)
    loss_module(windows)["loss_flow"].backward()
    unused = [name for name, p in policy.named_parameters() if p.requires_grad and p.grad is None]
    for name, p in policy.named_parameters():
        if name in unused:
            p.requires_grad_(False)
    policy.zero_grad(set_to_none=True)
    return unused
