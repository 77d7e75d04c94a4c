"""The DiT action expert: padding mask, access sites, context reuse."""

import torch
from tensordict import TensorDict

from recast_rl.config import preset
from recast_rl.model.action_expert import ActionExpert
from recast_rl.model.memory import NoMemory, SharedMemory


def _expert():
    torch.manual_seed(0)
    cfg = preset("tiny")
    expert = ActionExpert(cfg.expert)
    with torch.no_grad():  # leave the zero-initialised adaLN so flow time matters in these tests
        for block in expert.blocks:
            block.modulation.weight.normal_(0, 0.1)
    return cfg, expert


def test_padded_and_unpadded_context_give_the_same_output():
    cfg, expert = _expert()
    memory = SharedMemory(cfg.memory)
    b, length, pad = 2, 5, 3
    tokens = torch.randn(b, length, cfg.expert.context_dim)
    mask = torch.ones(b, length, dtype=torch.bool)
    padded = torch.cat([tokens, 100 * torch.randn(b, pad, cfg.expert.context_dim)], dim=1)
    padded_mask = torch.cat([mask, torch.zeros(b, pad, dtype=torch.bool)], dim=1)
    x = torch.randn(1, b, cfg.expert.chunk_size, cfg.expert.action_dim)
    tau = torch.rand(1, b)
    state = memory.initial_state(b)
    v1, z1 = expert(x, tau, expert.encode_context(tokens, mask), memory, state)
    v2, z2 = expert(x, tau, expert.encode_context(padded, padded_mask), memory, state)
    torch.testing.assert_close(v1, v2, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(z1, z2, rtol=1e-5, atol=1e-5)
    # and the mask is not ignored: unmasking the junk changes the output
    v3, _ = expert(x, tau, expert.encode_context(padded, torch.ones_like(padded_mask)), memory, state)
    assert not torch.allclose(v1, v3, atol=1e-3)


def test_write_features_shape_and_evaluations_are_independent():
    cfg, expert = _expert()
    memory = SharedMemory(cfg.memory)
    b = 3
    ctx = expert.encode_context(torch.randn(b, 6, cfg.expert.context_dim), torch.ones(b, 6, dtype=torch.bool))
    x = torch.randn(4, b, cfg.expert.chunk_size, cfg.expert.action_dim)
    tau = torch.rand(4, b)
    state = memory.initial_state(b)
    v, z = expert(x, tau, ctx, memory, state)
    assert v.shape == x.shape
    assert z.shape == (4, cfg.memory.num_sites, b, cfg.expert.num_slots, cfg.expert.width)
    v1, z1 = expert(x[1:2], tau[1:2], ctx, memory, state)  # evaluation 1 alone
    torch.testing.assert_close(v1[0], v[1], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(z1[:, :, 0], z[1:2, :, 0], rtol=1e-5, atol=1e-5)


def test_only_slots_read_the_state_and_the_state_matters():
    cfg, expert = _expert()
    memory = SharedMemory(cfg.memory)
    b = 2
    ctx = expert.encode_context(torch.randn(b, 4, cfg.expert.context_dim), torch.ones(b, 4, dtype=torch.bool))
    x, tau = torch.randn(1, b, cfg.expert.chunk_size, cfg.expert.action_dim), torch.rand(1, b)
    state = memory.initial_state(b)
    other = TensorDict({k: v + torch.randn_like(v) for k, v in state.items()}, [b])
    calls = []
    original = memory.read

    def spy(h, s, site):
        calls.append(h.shape)
        return original(h, s, site)

    memory.read = spy
    v1, _ = expert(x, tau, ctx, memory, state)
    assert calls == [(1, b, cfg.expert.num_slots, cfg.expert.width)] * cfg.memory.num_sites
    v2, _ = expert(x, tau, ctx, memory, other)
    assert not torch.allclose(v1, v2)
    v_none, _ = expert(x, tau, ctx, NoMemory(), NoMemory().initial_state(b))
    assert v_none.shape == v1.shape
