"""The fast MLP f_W and the closed-form gradient of its write loss.

``f_W(x) = gelu(x @ w1 + b1) @ w2 + b2`` with exact (erf) GELU (the paper's form), or with
``inner_norm=True`` the TTT-MLP form ``f_W(x) = x + LN(gelu(x @ w1 + b1) @ w2 + b2)`` (LayerNorm
without affine parameters): the norm divides the write gradient by the output's scale, so a write
moves the output by O(1) whatever W's scale, and the output stays bounded. Shapes carry any leading dims
``[*S]`` shared by the state and its inputs (``[B]`` for the shared memory, ``[B, J]`` for the
layer-local one)::

    w1 [*S, M, Hd]   b1 [*S, Hd]   w2 [*S, Hd, M]   b2 [*S, M]   x [*S, L, M]

The write loss ``Σ_l weight_l · ‖f_W(k_l) - v_l‖²`` has its gradient written out by hand
(backpropagation through the two layers) so that deployment needs no autograd graph; the
expression is differentiable, so training still gets meta-gradients through it.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
LAYER_NORM_EPS = 1e-5  # F.layer_norm's default


def _bias(b: Tensor) -> Tensor:
    return b.unsqueeze(-2)  # [*S, 1, F]: broadcasts over the token dim


def fast_mlp(w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, x: Tensor, inner_norm: bool = False) -> Tensor:
    """f_W(x), [*S, L, M] -> [*S, L, M]. Extra leading dims of ``x`` broadcast against ``*S``."""
    hidden = torch.nn.functional.gelu(x @ w1 + _bias(b1))  # [*S, L, Hd]
    out = hidden @ w2 + _bias(b2)
    if not inner_norm:
        return out
    return x + torch.nn.functional.layer_norm(out, out.shape[-1:], eps=LAYER_NORM_EPS)


def gelu_derivative(u: Tensor) -> Tensor:
    """d/du [u·Φ(u)] = Φ(u) + u·φ(u) (exact GELU)."""
    cdf = 0.5 * (1.0 + torch.erf(u * _INV_SQRT2))
    pdf = torch.exp(-0.5 * u * u) * _INV_SQRT_2PI
    return cdf + u * pdf


def write_loss(w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, keys: Tensor, values: Tensor,
               weights: Tensor, inner_norm: bool = False) -> Tensor:
    """Σ_l weights_l · ‖f_W(k_l) - v_l‖², per state: keys/values [*S, L, M], weights [*S, L] -> [*S]."""
    residual = fast_mlp(w1, b1, w2, b2, keys, inner_norm) - values
    return (weights * residual.pow(2).sum(-1)).sum(-1)


def write_loss_grad(w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, keys: Tensor, values: Tensor,
                    weights: Tensor, inner_norm: bool = False) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Closed-form ∂(write_loss)/∂(w1, b1, w2, b2), each shaped like its parameter."""
    pre = keys @ w1 + _bias(b1)  # [*S, L, Hd]
    hidden = torch.nn.functional.gelu(pre)  # [*S, L, Hd]
    out = hidden @ w2 + _bias(b2)  # [*S, L, M]
    if inner_norm:
        centred = out - out.mean(-1, keepdim=True)  # [*S, L, M]
        inv_std = torch.rsqrt(centred.pow(2).mean(-1, keepdim=True) + LAYER_NORM_EPS)  # [*S, L, 1]
        normed = centred * inv_std  # LN(out) [*S, L, M]
        d_normed = 2.0 * weights.unsqueeze(-1) * (keys + normed - values)  # [*S, L, M]
        d_out = inv_std * (d_normed - d_normed.mean(-1, keepdim=True)
                           - normed * (d_normed * normed).mean(-1, keepdim=True))  # LN's backward
    else:
        d_out = 2.0 * weights.unsqueeze(-1) * (out - values)  # [*S, L, M]
    grad_w2 = hidden.transpose(-1, -2) @ d_out  # [*S, Hd, M]
    grad_b2 = d_out.sum(-2)  # [*S, M]
    d_pre = (d_out @ w2.transpose(-1, -2)) * gelu_derivative(pre)  # [*S, L, Hd]
    grad_w1 = keys.transpose(-1, -2) @ d_pre  # [*S, M, Hd]
    grad_b1 = d_pre.sum(-2)  # [*S, Hd]
    return grad_w1, grad_b1, grad_w2, grad_b2
