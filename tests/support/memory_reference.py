"""The shared memory's update written out directly from the paper (Eq. 3-5), one env at a time.

An independent reference for the closed-form step: MLP_W without norm, keys/values from LN(z),
the flow gate and softmax site weights, the loss ÷ (N·M) and ÷ C, η = η_0·exp(ρ).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict

from recast_rl.keys import FAST_STATE_FIELDS


def paper_update(memory, state: TensorDict, z: torch.Tensor, tau: torch.Tensor) -> dict[str, torch.Tensor]:
    """W_{t+1} per field [B, ...] for write features z [C, J, B, N, D] and flow times tau [C, B]."""
    c_evals, sites, batch, slots = z.shape[:4]
    cfg = memory.config
    alpha = torch.softmax(memory.site_logits, 0)
    eta = cfg.base_lr * torch.exp(memory.log_lr)
    out: dict[str, list[torch.Tensor]] = {k: [] for k in FAST_STATE_FIELDS}
    for b in range(batch):
        w = {k: state[k][b].clone().requires_grad_() for k in FAST_STATE_FIELDS}
        loss = 0.0
        for c in range(c_evals):
            for j in range(sites):
                zn = F.layer_norm(z[c, j, b], (cfg.width,))
                k, v = memory.key_proj[j](zn), memory.value_proj[j](zn)
                f = F.gelu(k @ w["w1"] + w["b1"]) @ w["w2"] + w["b2"]
                loss = loss + memory.flow_gate(tau[c, b]) * alpha[j] * (f - v).pow(2).sum() / (slots * cfg.memory_dim)
        grads = torch.autograd.grad(loss / c_evals, list(w.values()))
        for (name, w_b), g in zip(w.items(), grads, strict=True):
            out[name].append(w_b - eta * g)
    return {k: torch.stack(v) for k, v in out.items()}
