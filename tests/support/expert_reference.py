"""A straightforward reference for one policy evaluation and one memory write, option by option.

Written the plain way, independent of the optimised code paths: every Linear called as a module,
every site and env in a Python loop, the fast MLP as a broadcast matmul, the write step by autograd
of the write loss (not the closed form), η and the weight-norm projection from ``MemoryConfig``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict

from recast_rl.keys import FAST_STATE_FIELDS
from recast_rl.model.action_expert import timestep_embedding


def _key_norm(cfg, x: torch.Tensor) -> torch.Tensor:
    if cfg.key_norm == "l2":
        return F.normalize(x, dim=-1)
    if cfg.key_norm == "rms":
        return F.rms_norm(x, x.shape[-1:])
    return x


def _mlp(cfg, w: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """f_W(x) for one state w (fields without batch dims) on x [..., M]."""
    out = F.gelu(x @ w["w1"] + w["b1"]) @ w["w2"] + w["b2"]
    return x + F.layer_norm(out, out.shape[-1:]) if cfg.inner_norm else out


def _site_state(memory, state: TensorDict, b: int, site: int) -> dict[str, torch.Tensor]:
    layer_local = memory.state_prefix != ()
    return {k: state[k][b, site] if layer_local else state[k][b] for k in FAST_STATE_FIELDS}


def reference_read(memory, h: torch.Tensor, state: TensorDict, site: int) -> torch.Tensor:
    """Eq. 2 env by env: h [C, B, N, D] -> h~ [C, B, N, D]."""
    query = _key_norm(memory.config, memory.query_proj[site](F.layer_norm(h, h.shape[-1:])))  # [C, B, N, M]
    recalled = torch.stack([_mlp(memory.config, _site_state(memory, state, b, site), query[:, b])
                            for b in range(h.shape[1])], dim=1)
    return h + torch.tanh(memory.read_gate[site]) * memory.out_proj[site](recalled)


def _attention(attn, x: torch.Tensor, source_kv: tuple[torch.Tensor, torch.Tensor], mask=None) -> torch.Tensor:
    s, length, width = x.shape
    q = attn.q(x).view(s, length, attn.num_heads, attn.head_dim).transpose(1, 2)
    out = F.scaled_dot_product_attention(q, *source_kv, attn_mask=None if mask is None else mask[:, None, None, :])
    return attn.o(out.transpose(1, 2).reshape(s, length, width))


def reference_forward(expert, memory, noisy_actions: torch.Tensor, tau: torch.Tensor, context, state: TensorDict):
    """Velocity [C, B, H, d_a] and write features [C, J, B, N, D] of ``ActionExpert.forward``."""
    c, b, horizon, _ = noisy_actions.shape
    n, width = expert.config.num_slots, expert.config.width
    cond = expert.time_mlp(timestep_embedding(tau, expert.config.time_embed_dim).to(noisy_actions.dtype))
    cond = cond.reshape(c * b, width)
    actions = expert.action_in(noisy_actions) + expert.action_pos
    x = torch.cat([expert.slots.expand(c, b, n, width), actions], dim=2).reshape(c * b, n + horizon, width)
    features = []
    for i, block in enumerate(expert.blocks):
        shift, scale = block.modulation(cond).unsqueeze(1).chunk(2, dim=-1)
        h = block.norm(x) * (1 + scale) + shift
        if block.cross:
            site = i // 2
            kv = [t.repeat(c, *([1] * (t.dim() - 1))) for t in (context.keys[site], context.values[site])]
            x = x + _attention(block.attn, h, kv, context.mask.repeat(c, 1))
        else:
            x = x + _attention(block.attn, h, block.attn.project_kv(h))
        x = x + block.mlp(block.mlp_norm(x))
        if block.cross and memory.has_state:
            read = reference_read(memory, x[:, :n].reshape(c, b, n, width), state, i // 2)
            x = torch.cat([read.reshape(c * b, n, width), x[:, n:]], dim=1)
        if not block.cross:
            features.append(x[:, :n].reshape(c, b, n, width))
    velocity = expert.action_out(expert.out_norm(x[:, n:])).reshape(c, b, horizon, -1)
    return velocity, torch.stack(features, dim=1)


def reference_update(memory, state: TensorDict, z: torch.Tensor, tau: torch.Tensor) -> dict[str, torch.Tensor]:
    """W_{t+1} per field [B, ...] for write features z [C, J, B, N, D], flow times tau [C, B] (no guard)."""
    cfg = memory.config
    c_evals, sites, batch, slots = z.shape[:4]
    layer_local = memory.state_prefix != ()
    zn = F.layer_norm(z.detach(), (cfg.width,))
    if cfg.step_size == "bounded":
        eta = cfg.max_lr * torch.sigmoid(memory.log_lr)
    else:
        eta = cfg.base_lr * torch.exp(memory.log_lr)
    eta = eta * memory.step_scale
    out: dict[str, list[torch.Tensor]] = {k: [] for k in FAST_STATE_FIELDS}
    for b in range(batch):
        w = {k: state[k][b].clone().requires_grad_() for k in FAST_STATE_FIELDS}
        losses = [torch.zeros((), dtype=z.dtype) for _ in range(sites)]
        for c in range(c_evals):
            for j in range(sites):
                keys = _key_norm(cfg, memory.key_proj[j](zn[c, j, b]))  # [N, M]
                values = memory.value_proj[j](zn[c, j, b])
                if layer_local:
                    weight = memory.flow_gate[j](tau[c, b]) / (c_evals * slots * cfg.memory_dim)
                    w_site = {k: v[j] for k, v in w.items()}
                else:
                    alpha = torch.softmax(memory.site_logits, 0)[j]
                    weight = memory.flow_gate(tau[c, b]) * alpha / (c_evals * slots * cfg.memory_dim)
                    w_site = w
                token_weight = weight.expand(slots)
                losses[j] = losses[j] + (token_weight * (_mlp(cfg, w_site, keys) - values).pow(2).sum(-1)).sum()
        grads = torch.autograd.grad(sum(losses), list(w.values()), create_graph=True)
        for (name, w_b), g in zip(w.items(), grads, strict=True):
            step = eta.view(-1, *([1] * (g.dim() - 1))) if layer_local else eta
            new = w_b - step * g
            if cfg.weight_norm and name in ("w1", "w2"):
                new = new * (memory.init_state[name].norm(dim=-2, keepdim=True) / new.norm(dim=-2, keepdim=True))
            out[name].append(new)
    return {k: torch.stack(v) for k, v in out.items()}
