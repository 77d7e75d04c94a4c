"""Optimiser, learning-rate schedule and EMA of the training recipe."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from recast_rl.core.validation import require


def make_optimizer(module: nn.Module, *, lr: float, weight_decay: float,
                   betas: tuple[float, float] = (0.9, 0.95)) -> torch.optim.AdamW:
    """AdamW; no weight decay on biases, norms, embeddings-as-vectors (params with < 2 dims)."""
    require(lr > 0, "optim.lr", lr, "a positive float")
    require(weight_decay >= 0, "optim.weight_decay", weight_decay, "a float >= 0")
    decay = [p for p in module.parameters() if p.requires_grad and p.dim() >= 2]
    no_decay = [p for p in module.parameters() if p.requires_grad and p.dim() < 2]
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    # foreach: one kernel per op over all tensors, not one per tensor (CPU too: 3.6 vs 5.7 ms per tiny step)
    return torch.optim.AdamW(groups, lr=lr, betas=tuple(betas), foreach=True)


class WarmupCosine:
    """LR factor: linear from 1/warmup to 1 over ``warmup`` steps, then cosine to ``min_ratio`` at ``total``.

    A class (not a lambda) so ``LambdaLR.state_dict()`` records its fields.
    """

    def __init__(self, warmup: int, total: int, min_ratio: float) -> None:
        require(isinstance(warmup, int) and warmup >= 0, "schedule.warmup_steps", warmup, "an int >= 0")
        require(isinstance(total, int) and total > warmup, "steps", total,
                f"an int > schedule.warmup_steps={warmup}")
        require(0.0 <= min_ratio <= 1.0, "schedule.min_lr_ratio", min_ratio, "a float in [0, 1]")
        self.warmup = warmup
        self.total = total
        self.min_ratio = min_ratio

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return (step + 1) / self.warmup
        progress = min(1.0, (step - self.warmup) / max(1, self.total - self.warmup))
        return self.min_ratio + (1.0 - self.min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_scheduler(optimizer: torch.optim.Optimizer, *, warmup_steps: int, total_steps: int,
                   min_lr_ratio: float = 0.1) -> torch.optim.lr_scheduler.LambdaLR:
    """Warmup + cosine decay, stepped once per optimiser step."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, WarmupCosine(warmup_steps, total_steps, min_lr_ratio))


class WarmupEMA:
    """``multi_avg_fn`` of an EMA whose decay ramps up: ``d_n = min(decay, (1 + n) / (10 + n))``.

    n counts the averages taken so far; without the ramp an EMA of decay 0.999 would still be
    mostly the initial weights after a few hundred steps. A class so the count it reads is
    AveragedModel's own ``n_averaged`` buffer (saved in checkpoints).
    """

    def __init__(self, decay: float) -> None:
        self.decay = decay

    def __call__(self, ema_params: list[Tensor], params: list[Tensor], num_averaged: Tensor) -> None:
        n = float(num_averaged)  # one scalar per step (a device sync on CUDA; negligible next to a step)
        decay = min(self.decay, (1.0 + n) / (10.0 + n))
        torch._foreach_lerp_(ema_params, params, 1.0 - decay)


def make_ema(module: nn.Module, decay: float, *, warmup: bool = True) -> AveragedModel:
    """EMA copy of ``module``: ``ema ← d·ema + (1 - d)·θ`` after every step (``d = decay``, or
    :class:`WarmupEMA`'s ramp when ``warmup``).

    Buffers (normaliser statistics, the tokenizer fingerprint) are copied, not averaged.
    """
    require(0.0 <= decay < 1.0, "ema.decay", decay, "a float in [0, 1)")
    average = WarmupEMA(decay) if warmup else get_ema_multi_avg_fn(decay)
    ema = AveragedModel(module, multi_avg_fn=average, use_buffers=False)
    ema.requires_grad_(False)
    return ema
