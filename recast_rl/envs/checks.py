"""Checks the project's envs apply to what a caller sends them, before anything steps or resets.

- :func:`check_action`: one env step's action: its shape is the action spec's, every entry finite;
  returned detached (an action is data: a policy called outside ``torch.no_grad()`` hands over a
  tensor that requires grad, which the simulator cannot turn into numpy).
- :func:`check_action_chunk`: one policy call's chunk ``[*B, H, d_a]`` (the chunked env), the same
  checks on the whole chunk, so a bad entry at step 5 is refused before step 1 runs.
- :func:`check_reset_kwargs`: the keywords a base env's ``_reset`` honours; ``seed=`` is refused with
  a pointer to ``set_seed`` (see :data:`SEED_IN_RESET`).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

import torch

#: Why ``env.reset(seed=...)`` is refused rather than honoured (TorchRL's EnvBase API).
SEED_IN_RESET = (
    "TorchRL envs are seeded with env.set_seed(seed) before env.reset(), not with reset(seed=...): "
    "set_seed also seeds the transforms and, in a ParallelEnv, gives every worker its own seed "
    "(seed, seed + 1, ...), where a reset keyword would reach every worker unchanged"
)


def _entries(values: torch.Tensor, limit: int = 4) -> list[float]:
    """Up to ``limit`` values of a tensor as Python floats (for messages)."""
    return [float(v) for v in values.reshape(-1)[:limit].tolist()]


def check_action(action: Any, expected_shape: Sequence[int], *, where: str) -> torch.Tensor:
    """``action`` as a detached tensor of shape ``expected_shape`` with finite entries, or a ValueError.

    Args:
        action: what the caller put at ``"action"``.
        expected_shape: the action spec's shape, e.g. ``(4,)`` or ``(N, 4)``.
        where: the env, for the message (e.g. ``"ManiSkillEnv(PushCube-v1)"``).
    """
    expected = tuple(int(d) for d in expected_shape)
    if not isinstance(action, torch.Tensor):
        raise ValueError(f"{where}: action is a {type(action).__name__}; expected a tensor of shape {list(expected)}")
    action = action.detach()
    if tuple(action.shape) != expected:
        raise ValueError(
            f"{where}: action has shape {list(action.shape)}; expected {list(expected)} (the action spec's "
            "[*batch, d_a]); nothing was stepped"
        )
    bad = ~torch.isfinite(action)
    if bad.any():
        raise ValueError(
            f"{where}: action holds {int(bad.sum())} non-finite entries (e.g. {_entries(action[bad])}); expected "
            "finite values (out-of-range ones are clipped and counted, non-finite ones are refused); nothing was "
            "stepped"
        )
    return action


def check_action_chunk(chunk: Any, batch_shape: Sequence[int], chunk_size: int | None, action_dim: int, *,
                       key: Any = "action") -> torch.Tensor:
    """One policy call's chunk ``[*B, H, d_a]`` checked whole before its first step: shape, finite entries.

    Args:
        chunk: what the caller put at ``key``.
        batch_shape: the env's batch shape ``B``.
        chunk_size: ``H``; ``None`` accepts any length >= 1.
        action_dim: ``d_a`` of one env step.
        key: the chunk's key, for the message.
    """
    batch = tuple(int(d) for d in batch_shape)
    H = "H" if chunk_size is None else int(chunk_size)
    expected = [*batch, H, int(action_dim)]
    if not isinstance(chunk, torch.Tensor):
        raise ValueError(f"{key!r} is a {type(chunk).__name__}; expected a tensor of shape {expected}")
    chunk = chunk.detach()
    shape = tuple(chunk.shape)
    length_ok = len(shape) == len(batch) + 2 and (chunk_size is None or shape[len(batch)] == chunk_size)
    if not (length_ok and shape[: len(batch)] == batch and shape[-1] == action_dim and chunk.numel() > 0):
        hint = ""
        if len(shape) == len(batch) + 2 and shape[-1] == action_dim and chunk_size is not None:
            hint = f": a chunk of {shape[len(batch)]} actions, this env runs exactly H={chunk_size} per policy call"
        elif len(shape) == len(batch) + 1:
            hint = ": one action without the chunk dimension (a chunk is [*batch, H, d_a])"
        elif len(shape) >= 1 and shape[-1] != action_dim:
            hint = f": actions of width {shape[-1]}, this env's actions have d_a={action_dim}"
        raise ValueError(f"{key!r} has shape {list(shape)}; expected {expected}{hint}; nothing was stepped")
    bad = ~torch.isfinite(chunk)
    if bad.any():
        steps = sorted({int(i) for i in bad.nonzero()[:, len(batch)].tolist()})
        raise ValueError(
            f"{key!r} holds {int(bad.sum())} non-finite entries (e.g. {_entries(chunk[bad])}) at chunk steps "
            f"{steps}; expected finite values; nothing was stepped"
        )
    return chunk


def check_reset_kwargs(where: str, kwargs: Mapping[str, Any], accepted: Collection[str] = ()) -> None:
    """Refuse ``reset(**kwargs)`` keywords a base env would otherwise ignore: ``seed`` (use ``set_seed``)
    and any not in ``accepted``."""
    if "seed" in kwargs:
        raise TypeError(
            f"{where}: reset(seed={kwargs['seed']!r}) is not supported; expected env.set_seed({kwargs['seed']!r}) "
            f"then env.reset(). {SEED_IN_RESET}"
        )
    unknown = sorted(k for k in kwargs if k not in accepted)
    if unknown:
        raise TypeError(
            f"{where}: reset() got keyword(s) {unknown} it would ignore; expected "
            f"{sorted(accepted) if accepted else 'none'} (seed with env.set_seed)"
        )
