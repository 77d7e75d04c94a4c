"""Flow matching in the paper's (GR00T's) convention, and the Euler sampler used at deployment.

Convention (one only, used everywhere in recast-rl)::

    A^τ = (1 - τ)·ε + τ·A*          τ = 0 is pure noise, τ = 1 is the clean chunk
    u*  = A* - ε                    the velocity target, constant along the path
    τ   = (s - min(b, s)) / s       b ~ Beta(1.5, 1), s = 0.999   (training)
    deployment: A ← ε;  for c in 0..K-1:  A ← A + (1/K)·v(A, τ_c = c/K)

pi0 / openpi use the opposite direction: their time t = 1 - τ, their path
``x_t = t·ε + (1 - t)·A*`` and their target ``ε - A*`` = -u*, and they integrate from t = 1 to 0
with step -1/K. A pi0 velocity field v_pi0(x, t) therefore equals -v(x, 1 - t) here.

The Beta(1.5, 1) density grows with b, so b near 1 (τ near 0, the noisy end) is drawn most often;
``min(b, s)`` keeps τ ≥ 0 and the largest τ is 1 (b ≤ 1 - s maps to τ = 1 - b/s).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

TIME_SAMPLING_CUTOFF = 0.999  # s
TIME_BETA_ALPHA = 1.5  # b ~ Beta(1.5, 1)


def sample_flow_time(shape: torch.Size | tuple[int, ...], device: torch.device | str | None = None,
                     generator: torch.Generator | None = None) -> Tensor:
    """Draw τ = (s - min(b, s)) / s with b ~ Beta(1.5, 1); returns float32 of ``shape`` in [0, 1]."""
    # Beta(a, 1) has CDF b^a, so b = U^(1/a) with U ~ Uniform(0, 1): exact and generator-friendly.
    uniform = torch.rand(shape, device=device, generator=generator)
    b = uniform.pow(1.0 / TIME_BETA_ALPHA)
    s = TIME_SAMPLING_CUTOFF
    return (s - b.clamp(max=s)) / s


def interpolate(actions: Tensor, noise: Tensor, tau: Tensor) -> Tensor:
    """A^τ = (1 - τ)·ε + τ·A*.  actions, noise: [..., H, d_a]; tau: [...]."""
    t = tau[..., None, None]
    return (1.0 - t) * noise + t * actions


def velocity_target(actions: Tensor, noise: Tensor) -> Tensor:
    """u* = A* - ε, [..., H, d_a]."""
    return actions - noise


def euler_grid(num_steps: int) -> list[float]:
    """Deployment grid τ_c = c / K for c = 0..K-1 (each step has size 1/K)."""
    if num_steps <= 0:
        raise ValueError(f"num_steps={num_steps!r} is invalid: expected a positive integer")
    return [c / num_steps for c in range(num_steps)]


def euler_sample(velocity_fn: Callable[[Tensor, Tensor], Tensor], noise: Tensor, num_steps: int) -> Tensor:
    """Integrate dA/dτ = v(A, τ) from τ = 0 (noise [B, H, d_a]) to τ = 1 with K Euler steps."""
    actions = noise
    dt = 1.0 / num_steps
    for tau_c in euler_grid(num_steps):
        tau = torch.full(noise.shape[:-2], tau_c, dtype=noise.dtype, device=noise.device)  # [B]
        actions = actions + dt * velocity_fn(actions, tau)
    return actions
