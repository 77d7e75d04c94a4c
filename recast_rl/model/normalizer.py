"""Normalisation statistics held by the policy, so a checkpoint acts on raw env observations.

Each field (``proprio``, ``task_state``, ``action``) is standardised: ``(x - mean) / std``. The
statistics are buffers (saved with the policy); until ``set_statistics`` is called they are the
identity (mean 0, std 1). Standard deviations below ``MIN_STD`` are raised to it so a feature that
was constant in the demos (a fixed object colour) cannot blow up when it differs at test time.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

MIN_STD = 1e-2
FIELDS: tuple[str, ...] = ("proprio", "task_state", "action")


class Normalizer(nn.Module):
    def __init__(self, dims: dict[str, int]) -> None:
        super().__init__()
        unknown = set(dims) - set(FIELDS)
        if unknown:
            raise ValueError(f"normalizer fields {sorted(unknown)} are unknown: expected a subset of {FIELDS}")
        self.dims = dict(dims)
        for name, dim in dims.items():
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))

    def set_statistics(self, name: str, mean: Tensor, std: Tensor) -> None:
        """Install the statistics of one field (float [dim] each)."""
        if name not in self.dims:
            raise ValueError(f"field={name!r} is not normalised by this policy: expected one of {sorted(self.dims)}")
        expected = (self.dims[name],)
        for label, value in (("mean", mean), ("std", std)):
            if tuple(value.shape) != expected:
                raise ValueError(f"{name} {label} has shape {tuple(value.shape)}: expected {expected}")
            if not torch.isfinite(value).all():
                raise ValueError(f"{name} {label} has non-finite entries")
        if (std < 0).any():
            raise ValueError(f"{name} std has negative entries: {std.tolist()}")
        getattr(self, f"{name}_mean").copy_(mean)
        getattr(self, f"{name}_std").copy_(std.clamp(min=MIN_STD))

    def normalize(self, name: str, x: Tensor) -> Tensor:
        return (x - getattr(self, f"{name}_mean")) / getattr(self, f"{name}_std")

    def denormalize(self, name: str, x: Tensor) -> Tensor:
        return x * getattr(self, f"{name}_std") + getattr(self, f"{name}_mean")
