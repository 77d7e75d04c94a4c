"""Validation: the EMA policy's flow-matching loss on fixed held-out windows and noise."""

from __future__ import annotations

from collections.abc import Callable

import torch
from omegaconf import DictConfig

from recast_rl.data import DemoStore
from recast_rl.train.spec import RecipeSpec

#: the validation RNGs are seeded ``seed + VAL_SEED_OFFSET`` (data) and one more (noise)
VAL_SEED_OFFSET = 7_777


class Validator:
    """Mean ``loss_flow`` of the EMA policy on fixed held-out windows and noise (reseeded per call)."""

    def __init__(self, cfg: DictConfig, spec: RecipeSpec, store: DemoStore, ema_policy: torch.nn.Module,
                 episodes: torch.Tensor, device: torch.device, balance_by: dict[int, str] | None) -> None:
        self.seed = cfg.seed + VAL_SEED_OFFSET
        self.batches = cfg.val_batches
        self.data_gen = torch.Generator()
        self.noise_gen = torch.Generator(device=device)
        self.data = spec.windows(store, ema_policy, episodes, self.data_gen, balance_by=balance_by)
        self.loss = spec.loss(ema_policy, self.noise_gen, training=False)
        self.device = device

    @torch.no_grad()
    def __call__(self, autocast: Callable[[], torch.autocast]) -> float:
        self.data_gen.manual_seed(self.seed)
        self.noise_gen.manual_seed(self.seed + 1)
        total = 0.0
        for _ in range(self.batches):
            with autocast():
                total += float(self.loss(self.data.sample().to(self.device))["loss_flow"])
        return total / self.batches
