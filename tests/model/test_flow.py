"""The flow convention: interpolation, target, time sampling and the Euler grid."""

import pytest
import torch

from recast_rl.model import flow


def test_interpolation_endpoints_and_target():
    a, e = torch.randn(3, 8, 2), torch.randn(3, 8, 2)
    torch.testing.assert_close(flow.interpolate(a, e, torch.zeros(3)), e)
    torch.testing.assert_close(flow.interpolate(a, e, torch.ones(3)), a)
    tau = torch.rand(3)
    path = flow.interpolate(a, e, tau)
    # d/dτ A^τ = A* - ε = u*
    eps = 1e-3
    derivative = (flow.interpolate(a, e, tau + eps) - path) / eps
    torch.testing.assert_close(derivative, flow.velocity_target(a, e), rtol=1e-3, atol=1e-3)


def test_time_sampling_matches_beta_schedule():
    g = torch.Generator().manual_seed(0)
    tau = flow.sample_flow_time((200_000,), generator=g)
    assert tau.min() >= 0 and tau.max() <= 1
    # τ = 1 - b/s with b ~ Beta(1.5, 1): P(τ > x) = P(b < s(1-x)) = (s(1-x))^1.5
    for x in (0.1, 0.5, 0.9):
        expected = (0.999 * (1 - x)) ** 1.5
        assert abs((tau > x).float().mean().item() - expected) < 5e-3
    # E[b] = 1.5/2.5 = 0.6 -> E[τ] = 1 - 0.6/0.999
    assert abs(tau.mean().item() - (1 - 0.6 / 0.999)) < 3e-3


def test_euler_grid_and_exact_integration_of_a_straight_path():
    assert flow.euler_grid(4) == [0.0, 0.25, 0.5, 0.75]
    with pytest.raises(ValueError, match="num_steps"):
        flow.euler_grid(0)
    target, noise = torch.randn(2, 8, 3), torch.randn(2, 8, 3)
    seen = []

    def velocity(actions, tau):
        seen.append(tau.clone())
        return flow.velocity_target(target, noise)  # the true field of the straight path

    out = flow.euler_sample(velocity, noise, num_steps=4)
    torch.testing.assert_close(out, target)
    assert [t[0].item() for t in seen] == [0.0, 0.25, 0.5, 0.75]
