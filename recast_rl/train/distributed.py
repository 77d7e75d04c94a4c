"""Running the same recipe under ``torchrun``: process group, device, rank-offset seeds, gathering.

``torchrun --nproc_per_node=N recipes/train.py ...`` sets ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK``; :func:`init_distributed` then joins a process group (nccl on CUDA, gloo on CPU).
Without those variables everything runs as one process (rank 0 of 1) and no group is created.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

#: each rank draws its windows and noise from ``seed + RANK_SEED_OFFSET * rank``
RANK_SEED_OFFSET = 1_000_003


@dataclass(frozen=True)
class DistInfo:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    def seed(self, base: int) -> int:
        return base + RANK_SEED_OFFSET * self.rank


def init_distributed(device: str) -> DistInfo:
    """Join the torchrun process group if there is one; pick this rank's device.

    ``device="cuda"`` under torchrun becomes ``cuda:<LOCAL_RANK>``.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError(f"device={device!r} but CUDA is not available on this machine; use device=cpu")
        dev = torch.device("cuda", local_rank if world_size > 1 else (dev.index or 0))
        torch.cuda.set_device(dev)
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    return DistInfo(rank, world_size, local_rank, dev)


def gather_objects(info: DistInfo, obj: Any) -> list[Any]:
    """``[obj of rank 0, obj of rank 1, ...]`` on every rank (just ``[obj]`` without a group)."""
    if not info.enabled:
        return [obj]
    out: list[Any] = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def close_distributed(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()


def parameter_digest(module: torch.nn.Module) -> str:
    """sha256 of every parameter's bytes, in order: equal on all ranks iff their weights are identical."""
    import hashlib

    digest = hashlib.sha256()
    for p in module.parameters():
        digest.update(p.detach().cpu().reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def mean_over_ranks(info: DistInfo, value: torch.Tensor) -> torch.Tensor:
    """The mean of a scalar over all ranks (collective; the value itself without a group)."""
    if not info.enabled:
        return value
    value = value.detach().clone()
    dist.all_reduce(value, op=dist.ReduceOp.SUM)
    return value / info.world_size
