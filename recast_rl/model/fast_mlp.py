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

import torch
from torch import Tensor

LAYER_NORM_EPS = 1e-5  # F.layer_norm's default


def _bias(b: Tensor) -> Tensor:
    return b.unsqueeze(-2)  # [*S, 1, F]: broadcasts over the token dim


def _affine(x: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """x @ w + b over the token dim: x [*S, L, F_in], w [*S, F_in, F_out], b [*S, F_out] -> [*S, L, F_out]."""
    if x.dim() == 3:  # one state per env: a single fused batched GEMM with the bias added in place
        return torch.baddbmm(_bias(b), x, w)
    return x @ w + _bias(b)


def fast_mlp(w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, x: Tensor, inner_norm: bool = False) -> Tensor:
    """f_W(x), [*S, L, M] -> [*S, L, M]. Extra leading dims of ``x`` broadcast against ``*S``.

    Extra leading dims ``[*E]`` (the C flow evaluations of a read, ``x [*E, *S, L, M]``) are folded into
    the token dim, so each state is applied by one GEMM over all E·L tokens instead of being broadcast
    (copied) E times.
    """
    extra = x.dim() - w1.dim()
    if extra <= 0:
        return _fast_mlp_tokens(w1, b1, w2, b2, x, inner_norm)
    state_dims = w1.dim() - 2
    lead, tokens = x.shape[:extra], x.shape[-2]
    moved = x.movedim(tuple(range(extra)), tuple(range(state_dims, state_dims + extra)))  # [*S, *E, L, M]
    folded = moved.reshape(*moved.shape[:state_dims], -1, x.shape[-1])  # [*S, E·L, M]
    out = _fast_mlp_tokens(w1, b1, w2, b2, folded, inner_norm)  # [*S, E·L, M]
    out = out.reshape(*moved.shape[:state_dims], *lead, tokens, out.shape[-1])  # [*S, *E, L, M]
    return out.movedim(tuple(range(state_dims, state_dims + extra)), tuple(range(extra)))  # [*E, *S, L, M]


def _fast_mlp_tokens(w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, x: Tensor, inner_norm: bool) -> Tensor:
    """f_W(x) with x's leading dims equal to the state's: [*S, L, M] -> [*S, L, M]."""
    out = _affine(torch.nn.functional.gelu(_affine(x, w1, b1)), w2, b2)  # [*S, L, M]
    if not inner_norm:
        return out
    return x + torch.nn.functional.layer_norm(out, out.shape[-1:], eps=LAYER_NORM_EPS)


def write_loss(w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, keys: Tensor, values: Tensor,
               weights: Tensor, inner_norm: bool = False) -> Tensor:
    """Σ_l weights_l · ‖f_W(k_l) - v_l‖², per state: keys/values [*S, L, M], weights [*S, L] -> [*S]."""
    residual = fast_mlp(w1, b1, w2, b2, keys, inner_norm) - values
    return (weights * residual.pow(2).sum(-1)).sum(-1)


def write_loss_grad(w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, keys: Tensor, values: Tensor,
                    weights: Tensor, inner_norm: bool = False) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Closed-form ∂(write_loss)/∂(w1, b1, w2, b2), each shaped like its parameter."""
    pre = _affine(keys, w1, b1)  # [*S, L, Hd]
    hidden = torch.nn.functional.gelu(pre)  # [*S, L, Hd]
    out = _affine(hidden, w2, b2)  # [*S, L, M]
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
    # d_hidden · GELU'(pre) as one fused kernel (differentiable: autograd has its double backward)
    d_pre = torch.ops.aten.gelu_backward(d_out @ w2.transpose(-1, -2), pre)  # [*S, L, Hd]
    grad_w1 = keys.transpose(-1, -2) @ d_pre  # [*S, M, Hd]
    grad_b1 = d_pre.sum(-2)  # [*S, Hd]
    return grad_w1, grad_b1, grad_w2, grad_b2
