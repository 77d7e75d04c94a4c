"""The optimised expert and memory (stacked projections, folded fast-MLP GEMMs, precomputed
conditioning, plain tensors inside the forward) against a straightforward reference, to 1e-6, for one
evaluation (a deployment step's read) and two, and for the write with and without a graph."""

import pytest
import torch
from tensordict import TensorDict

from recast_rl.keys import FAST_STATE_FIELDS
from recast_rl.model.action_expert import euler_chunk
from recast_rl.policy import RecastPolicy
from tests.support.expert_reference import reference_forward, reference_update

B = 3


def _policy(memory_kind: str, flavour: str, **overrides) -> RecastPolicy:
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", memory_kind, action_dim=4, proprio_dim=6, memory_flavour=flavour,
                                      **overrides)
    with torch.no_grad():  # off the init: zero modulations, biases and equal logits would hide terms
        for p in policy.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return policy.double()  # float64: a 1e-6 tolerance then catches algebra, not summation order


def _inputs(policy: RecastPolicy, evaluations: int = 2):
    torch.manual_seed(1)
    obs = TensorDict({"proprio": torch.randn(B, 6, dtype=torch.float64)}, batch_size=[B])
    obs.set("instruction", ["press red", "press green twice", "stack"])
    context = policy.encode(obs)
    cfg = policy.config.expert
    state = policy.memory.initial_state(B)
    state = TensorDict({k: v + 0.1 * torch.randn_like(v) for k, v in state.items()}, [B])
    return (context, state, torch.randn(evaluations, B, cfg.chunk_size, cfg.action_dim, dtype=torch.float64),
            torch.rand(evaluations, B, dtype=torch.float64))


CASES = [("shared", "fast", {}), ("shared", "paper", {}), ("layer_local", "fast", {}), ("none", "paper", {})]


@pytest.mark.parametrize("evaluations", [1, 2], ids=["C=1", "C=2"])  # C = 1: a deployment step's read
@pytest.mark.parametrize(("memory_kind", "flavour", "overrides"), CASES)
def test_forward_and_update_match_the_reference(memory_kind, flavour, overrides, evaluations):
    policy = _policy(memory_kind, flavour, **overrides)
    context, state, actions, tau = _inputs(policy, evaluations)
    velocity, features = policy.expert(actions, tau, context, policy.memory, state)
    ref_velocity, ref_features = reference_forward(policy.expert, policy.memory, actions, tau, context, state)
    torch.testing.assert_close(velocity, ref_velocity, rtol=0, atol=1e-6)
    torch.testing.assert_close(features, ref_features, rtol=0, atol=1e-6)
    if not policy.memory.has_state:
        return
    policy.memory.step_scale = 0.7
    next_state = policy.memory.update(state, features, tau)
    expected = reference_update(policy.memory, state, features, tau)
    for name in FAST_STATE_FIELDS:
        torch.testing.assert_close(next_state[name], expected[name], rtol=0, atol=1e-6)
    # and the meta-gradient the training objective takes through the step agrees too
    probe = sum((next_state[k] * torch.cos(torch.arange(next_state[k].numel()).view_as(next_state[k]))).sum()
                for k in FAST_STATE_FIELDS)
    ref_probe = sum((expected[k] * torch.cos(torch.arange(expected[k].numel()).view_as(expected[k]))).sum()
                    for k in FAST_STATE_FIELDS)
    params = [policy.memory.key_proj[0].weight, policy.memory.value_proj[1].weight, policy.memory.log_lr]
    for got, want in zip(torch.autograd.grad(probe, params, retain_graph=True),
                         torch.autograd.grad(ref_probe, params), strict=True):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    with torch.no_grad():  # a deployment write: no graph
        deployed = policy.memory.update(state, features, tau)
    for name in FAST_STATE_FIELDS:
        torch.testing.assert_close(deployed[name], expected[name], rtol=0, atol=1e-6)


def test_euler_chunk_matches_step_by_step_reference():
    """The sampler's precomputed conditioning for all K steps gives the same chunk and features."""
    policy = _policy("shared", "fast")
    context, state, actions, _ = _inputs(policy)
    k = policy.config.num_flow_steps
    with torch.no_grad():
        chunk, features, taus = euler_chunk(policy.expert, policy.memory, context, actions[0], state, k)
        x, ref_features = actions[:1], []
        for step in range(k):
            tau = torch.full((1, B), step / k, dtype=torch.float64)
            v, z = reference_forward(policy.expert, policy.memory, x, tau, context, state)
            x = x + v / k
            ref_features.append(z)
    torch.testing.assert_close(chunk, x[0], rtol=0, atol=1e-6)
    torch.testing.assert_close(features, torch.cat(ref_features), rtol=0, atol=1e-6)
    torch.testing.assert_close(taus, torch.arange(k, dtype=torch.float64).div(k)[:, None].expand(k, B))
