"""GR00T-style DiT action expert with memory access sites.

The token sequence is ``[N latent slots | H action tokens]``. Blocks alternate cross-attention
(every token attends to the vision-language context, padding masked) and self-attention (over
slots and action tokens). Access site j sits on block pair j: the memory is *read* into the slots
right after cross-attention block j, and the slots after the following self-attention block are
site j's *write features* z_j. Action tokens never read the memory directly; they meet the
adapted slots in the next self-attention block. Flow time τ conditions every block through an
adaptive LayerNorm (shift and scale from a τ embedding).

All tensors may carry a leading evaluation dim C (flow evaluations or training replicas) before
the env batch B: ``noisy_actions [C, B, H, d_a]``, ``tau [C, B]``. The context is per env ([B])
and its keys/values are computed once per policy call (``encode_context``) and reused by every
evaluation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import Tensor, nn

from recast_rl.config import ExpertConfig
from recast_rl.model import flow
from recast_rl.model.memory import FastState, LayerLocalMemory, NoMemory, SharedMemory, state_fields

Memory = SharedMemory | LayerLocalMemory | NoMemory


@dataclass
class ContextCache:
    """Cross-attention keys/values of the VL context, per cross-attention block."""

    keys: list[Tensor]  # each [B, heads, L, head_dim]
    values: list[Tensor]  # each [B, heads, L, head_dim]
    mask: Tensor  # [B, L] bool, True = valid token

    @property
    def batch_size(self) -> int:
        return self.mask.shape[0]


def timestep_embedding(tau: Tensor, dim: int, max_period: float = 10_000.0) -> Tensor:
    """Sinusoidal embedding of τ·1000 (the DiT convention): [*S] -> [*S, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=tau.device, dtype=torch.float32) / half)
    angles = 1000.0 * tau.float()[..., None] * freqs  # [*S, half]
    emb = torch.cat([torch.cos(angles), torch.sin(angles)], dim=-1)
    return F.pad(emb, (0, dim % 2))


class Attention(nn.Module):
    """Multi-head attention on [*S, L, D] queries with precomputable keys/values."""

    def __init__(self, width: int, num_heads: int, kv_width: int | None = None) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = width // num_heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(kv_width or width, 2 * width)
        self.o = nn.Linear(width, width)

    def project_kv(self, source: Tensor) -> tuple[Tensor, Tensor]:
        """[B, L, D_kv] -> keys, values [B, heads, L, head_dim]."""
        b, length, _ = source.shape
        kv = F.linear(source, self.kv.weight, self.kv.bias).view(b, length, 2, self.num_heads, self.head_dim)
        return kv[:, :, 0].transpose(1, 2), kv[:, :, 1].transpose(1, 2)

    def forward(self, x: Tensor, keys: Tensor, values: Tensor, mask: Tensor | None = None) -> Tensor:
        """x [S, Lq, D]; keys/values [S, heads, Lk, hd]; mask [S, Lk] (True = attend)."""
        s, length, _ = x.shape
        q = F.linear(x, self.q.weight, self.q.bias).view(s, length, self.num_heads, self.head_dim).transpose(1, 2)
        attn_mask = None if mask is None else mask[:, None, None, :]  # [S, 1, 1, Lk]
        return self._attend(q, keys, values, attn_mask)

    def _attend(self, q: Tensor, keys: Tensor, values: Tensor, attn_mask: Tensor | None) -> Tensor:
        """q [S, heads, Lq, hd] -> the output projection of the attended values [S, Lq, D]."""
        s, _, length, _ = q.shape
        out = F.scaled_dot_product_attention(q, keys, values, attn_mask=attn_mask)  # [S, heads, Lq, hd]
        return F.linear(out.transpose(1, 2).reshape(s, length, -1), self.o.weight, self.o.bias)


class DiTBlock(nn.Module):
    """adaLN(τ) → attention → residual, then LN → MLP → residual. Cross- or self-attention."""

    def __init__(self, config: ExpertConfig, cross: bool) -> None:
        super().__init__()
        width = config.width
        self.cross = cross
        self.norm = nn.LayerNorm(width, elementwise_affine=False)
        self.modulation = nn.Linear(width, 2 * width)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)
        self.attn = Attention(width, config.num_heads, config.context_dim if cross else None)
        self.mlp_norm = nn.LayerNorm(width)
        hidden = int(config.mlp_ratio * width)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, width))

    def forward(self, x: Tensor, shift: Tensor, scale: Tensor,
                context_kv: tuple[Tensor, Tensor, Tensor] | None = None) -> Tensor:
        """x [S, L, D]; shift, scale [S, 1, D] (this block's adaLN shift and 1 + scale, from
        ``ActionExpert.modulations``); context_kv (keys, values [S, heads, Lk, hd], mask [S, Lk]) for a
        cross block."""
        h = torch.addcmul(shift, F.layer_norm(x, self.norm.normalized_shape, eps=self.norm.eps), scale)
        if self.cross:
            keys, values, mask = context_kv
            x = x + self.attn(h, keys, values, mask)
        else:
            x = x + self.attn(h, *self.attn.project_kv(h))
        up, act, down = self.mlp
        hidden = F.layer_norm(x, self.mlp_norm.normalized_shape, self.mlp_norm.weight, self.mlp_norm.bias,
                              self.mlp_norm.eps)
        hidden = F.gelu(F.linear(hidden, up.weight, up.bias), approximate=act.approximate)
        return x + F.linear(hidden, down.weight, down.bias)


class ActionExpert(nn.Module):
    """Predicts the flow velocity of an action chunk; exposes J memory access sites."""

    def __init__(self, config: ExpertConfig) -> None:
        super().__init__()
        self.config = config
        width = config.width
        self.slots = nn.Parameter(torch.randn(config.num_slots, width) * 0.02)  # [N, D]
        self.action_in = nn.Linear(config.action_dim, width)
        self.action_pos = nn.Parameter(torch.randn(config.chunk_size, width) * 0.02)  # [H, D]
        self.time_mlp = nn.Sequential(nn.Linear(config.time_embed_dim, width), nn.SiLU(), nn.Linear(width, width))
        self.blocks = nn.ModuleList(DiTBlock(config, cross=(i % 2 == 0)) for i in range(config.num_blocks))
        self.out_norm = nn.LayerNorm(width)
        self.action_out = nn.Linear(width, config.action_dim)

    @property
    def num_sites(self) -> int:
        return self.config.num_sites

    def encode_context(self, tokens: Tensor, mask: Tensor) -> ContextCache:
        """Precompute every cross-attention block's keys/values: tokens [B, L, D_ctx], mask [B, L]."""
        if tokens.dim() != 3 or tokens.shape[-1] != self.config.context_dim:
            raise ValueError(f"context tokens have shape {tuple(tokens.shape)}: expected "
                             f"[B, L, context_dim={self.config.context_dim}]")
        if mask.shape != tokens.shape[:2] or mask.dtype != torch.bool:
            raise ValueError(f"context mask has shape {tuple(mask.shape)} and dtype {mask.dtype}: "
                             f"expected bool {tuple(tokens.shape[:2])}")
        empty = ~mask.any(-1)
        if bool(empty.any()):
            raise ValueError(f"context mask has no valid token for batch rows {empty.nonzero().flatten().tolist()}")
        keys, values = [], []
        for block in self.blocks[0::2]:
            k, v = block.attn.project_kv(tokens)
            keys.append(k)
            values.append(v)
        return ContextCache(keys=keys, values=values, mask=mask)

    def modulations(self, tau: Tensor) -> Tensor:
        """Every block's adaLN shift and 1 + scale for flow times tau [*S] -> [*S, num_blocks, 2, D].

        The Euler sampler calls this once for all K flow times. The blocks' modulation layers stay
        separate GEMMs: concatenating their weights would copy them at every call and, with a graph,
        keep the copy for backward (at the paper width ~75 MB per forward).
        """
        embedding = timestep_embedding(tau, self.config.time_embed_dim)  # [*S, E], float32
        cond = self.time_mlp(embedding.to(self.slots.dtype))  # [*S, D]
        shift_scale = torch.stack([F.linear(cond, block.modulation.weight, block.modulation.bias)
                                   for block in self.blocks], dim=-2)  # [*S, num_blocks, 2D]
        shift_scale = shift_scale.unflatten(-1, (2, self.config.width))  # [*S, num_blocks, 2, D]
        return shift_scale + self._one_plus_scale.to(shift_scale.dtype)  # [*S, num_blocks, 2, D]

    @property
    def _one_plus_scale(self) -> Tensor:
        """[2, 1]: adds 0 to the shift row and 1 to the scale row of a block's modulation."""
        return torch.tensor([[0.0], [1.0]], device=self.slots.device)

    def forward(self, noisy_actions: Tensor, tau: Tensor, context: ContextCache, memory: Memory,
                state: TensorDict | FastState, modulations: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Velocity [C, B, H, d_a] and write features [C, J, B, N, D].

        noisy_actions [C, B, H, d_a] (A^τ); tau [C, B]; ``state`` is W_t [B] read by every site, as a
        TensorDict or its fields as plain tensors (``state_fields``; what a compiled caller passes).
        ``modulations`` [C, B, num_blocks, 2, D] is ``self.modulations(tau)``, computed here when not
        given (the Euler sampler computes it for all K flow times at once).
        """
        c, b, horizon, _ = noisy_actions.shape
        if horizon != self.config.chunk_size or tau.shape != (c, b) or context.batch_size != b:
            raise ValueError(
                f"noisy_actions {tuple(noisy_actions.shape)}, tau {tuple(tau.shape)}, context batch "
                f"{context.batch_size}: expected [C, B, H={self.config.chunk_size}, d_a], [C, B] and B")
        n, width = self.config.num_slots, self.config.width
        if modulations is None:
            modulations = self.modulations(tau)
        # shift and 1 + scale of every block, [C·B, 1, D] each, in block order
        shift_scale = modulations.reshape(c * b, 2 * len(self.blocks), 1, width).unbind(1)
        actions = F.linear(noisy_actions, self.action_in.weight, self.action_in.bias) + self.action_pos  # [C, B, H, D]
        slots = self.slots.expand(c, b, n, width)  # [C, B, N, D]
        x = torch.cat([slots, actions], dim=2).reshape(c * b, n + horizon, width)  # [C·B, N+H, D]
        mask = _repeat_evals(context.mask, c)  # [C·B, L]
        # plain tensors: one extraction per forward
        fields = state if isinstance(state, tuple) or not memory.has_state else state_fields(state)
        write_features = []
        for site in range(self.num_sites):
            cross, self_block = self.blocks[2 * site], self.blocks[2 * site + 1]
            kv = (_repeat_evals(context.keys[site], c), _repeat_evals(context.values[site], c), mask)
            x = cross(x, *shift_scale[4 * site:4 * site + 2], kv)
            slots_read = memory.read(x[:, :n].reshape(c, b, n, width), fields, site)  # [C, B, N, D]
            x = torch.cat([slots_read.reshape(c * b, n, width), x[:, n:]], dim=1)
            x = self_block(x, *shift_scale[4 * site + 2:4 * site + 4])
            write_features.append(x[:, :n].reshape(c, b, n, width))
        out_norm = F.layer_norm(x[:, n:], self.out_norm.normalized_shape, self.out_norm.weight, self.out_norm.bias,
                                self.out_norm.eps)
        velocity = F.linear(out_norm, self.action_out.weight, self.action_out.bias).reshape(c, b, horizon, -1)
        return velocity, torch.stack(write_features, dim=1)  # [C, J, B, N, D]


def sample_chunk(expert: ActionExpert, memory: Memory, context: ContextCache, noise: Tensor, state: TensorDict,
                 num_steps: int) -> tuple[Tensor, TensorDict]:
    """One deployment call: K Euler evaluations that all read W_t, then one update from their
    write features (C = K). noise [B, H, d_a] (τ = 0) -> chunk [B, H, d_a] (normalised), W_{t+1}."""
    actions, features, taus = euler_chunk(expert, memory, context, noise, state, num_steps)
    return actions, memory.update(state, features, taus)


def euler_chunk(expert: ActionExpert, memory: Memory, context: ContextCache, noise: Tensor,
                state: TensorDict | FastState, num_steps: int) -> tuple[Tensor, Tensor, Tensor]:
    """K Euler evaluations on τ_c = c/K, all reading W_t, without the update.

    noise [B, H, d_a] (τ = 0) -> chunk [B, H, d_a] (normalised), write features [K, J, B, N, D],
    flow times [K, B]. ``sample_chunk`` adds the update; the training objective's
    ``write_source="generated"`` runs this under ``torch.no_grad()`` and updates with the graph kept.
    """
    batch = noise.shape[0]
    actions = noise.unsqueeze(0)  # [1, B, H, d_a]
    grid = torch.tensor(flow.euler_grid(num_steps), dtype=noise.dtype, device=noise.device)  # [K]
    taus = grid[:, None].expand(num_steps, batch)  # [K, B]
    modulations = expert.modulations(taus)  # [K, B, blocks, 2, D]: every step's conditioning at once
    features = []
    for k in range(num_steps):
        v, z = expert(actions, taus[k:k + 1], context, memory, state, modulations[k:k + 1])
        actions = actions + v / num_steps
        features.append(z)
    return actions[0], torch.cat(features), taus  # features [K, J, B, N, D], taus [K, B]


def _repeat_evals(x: Tensor, num_evals: int) -> Tensor:
    """[B, ...] -> [C·B, ...] (``x`` itself when C = 1)."""
    if num_evals == 1:
        return x
    return x.unsqueeze(0).expand(num_evals, *x.shape).reshape(num_evals * x.shape[0], *x.shape[1:])
