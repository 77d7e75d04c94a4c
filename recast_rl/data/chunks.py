"""Per-frame action chunks of one whole episode: A*_t = a_t .. a_{t+H-1} and its pad mask."""

from __future__ import annotations

import torch


def action_chunks(actions: torch.Tensor, chunk_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Chunks of one episode's per-step actions.

    Args:
        actions: ``[T, d_a]``, the actions of one whole episode in env-step order.
        chunk_size: H.

    Returns:
        ``chunk [T, H, d_a]`` with ``chunk[t, k] = actions[t + k]`` where ``t + k < T`` and zeros
        past the episode end, and ``mask [T, H]`` bool, False exactly at those padded entries.
        Padded values are zeros, never copies of real actions: a loss must use the mask.
    """
    if actions.ndim != 2:
        raise ValueError(f"actions: expected [T, d_a], got shape {list(actions.shape)}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size (H) must be >= 1, got {chunk_size}")
    length, action_dim = actions.shape
    steps = torch.arange(length).unsqueeze(1) + torch.arange(chunk_size).unsqueeze(0)  # [T, H]
    mask = steps < length  # [T, H]
    padded = torch.cat([actions, actions.new_zeros(chunk_size, action_dim)])  # [T + H, d_a]
    chunk = padded[steps.clamp_max(length)]  # [T, H, d_a]; index T is a zero row
    return chunk, mask
