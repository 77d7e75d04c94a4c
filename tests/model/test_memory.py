"""Execution memory: Eq. 2-5, the closed-form step, the layer-local control and the guard."""

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from recast_rl.config import MemoryConfig, preset
from recast_rl.keys import FAST_STATE_FIELDS
from recast_rl.model.fast_mlp import write_loss_grad
from recast_rl.model.memory import (
    LayerLocalMemory,
    MemoryDivergenceError,
    NoMemory,
    SharedMemory,
    build_memory,
)
from tests.support.memory_reference import paper_update

CFG = MemoryConfig(width=12, num_sites=3, memory_dim=5, memory_hidden=7)
C, B, N = 2, 3, 4


def _perturbed(memory):
    """Move every parameter off its init so no term vanishes (e.g. zero biases, equal logits)."""
    torch.manual_seed(1)
    with torch.no_grad():
        for p in memory.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return memory


def _inputs(dtype=torch.float32):
    torch.manual_seed(2)
    z = torch.randn(C, CFG.num_sites, B, N, CFG.width, dtype=dtype)
    tau = torch.rand(C, B, dtype=dtype)
    return z, tau


def _random_state(memory, batch=B):
    state = memory.initial_state(batch)
    return TensorDict({k: (v + 0.1 * torch.randn_like(v)).detach() for k, v in state.items()}, [batch])


def _f(state, x):
    return F.gelu(x @ state["w1"] + state["b1"][..., None, :]) @ state["w2"] + state["b2"][..., None, :]


@pytest.mark.parametrize("cls", [SharedMemory, LayerLocalMemory])
@pytest.mark.parametrize("create_graph", [False, True])
def test_closed_form_step_matches_autograd(cls, create_graph):
    memory = _perturbed(cls(CFG)).double()
    state = _random_state(memory).apply(lambda t: t.double().requires_grad_())
    z, tau = _inputs(torch.float64)
    loss = memory.write_loss(state, z, tau).sum()
    auto = torch.autograd.grad(loss, [state[k] for k in FAST_STATE_FIELDS], create_graph=create_graph)
    keys, values, weights = memory._write_terms(z, tau)
    closed = write_loss_grad(*(state[k] for k in FAST_STATE_FIELDS), keys, values, weights)
    for a, c in zip(auto, closed, strict=True):
        torch.testing.assert_close(c, a, rtol=1e-5, atol=1e-12)
    if create_graph:  # the meta-gradients agree too: differentiate both through the key projection
        probes = [torch.randn_like(a) for a in auto]
        params = [memory.key_proj[0].weight, memory.value_proj[1].weight, memory.log_lr]
        params += [memory.site_logits] if cls is SharedMemory else []
        via_auto = torch.autograd.grad(sum((p * a).sum() for p, a in zip(probes, auto, strict=True)), params,
                                       retain_graph=True, allow_unused=True)
        via_closed = torch.autograd.grad(sum((p * c).sum() for p, c in zip(probes, closed, strict=True)),
                                         params, allow_unused=True)
        for a, c in zip(via_auto, via_closed, strict=True):
            if a is None:  # log_lr enters the step, not the write loss
                assert c is None
                continue
            assert a.abs().sum() > 0
            torch.testing.assert_close(c, a, rtol=1e-5, atol=1e-12)


def test_closed_form_matches_autograd_in_float32_to_1e5():
    memory = _perturbed(SharedMemory(CFG))
    state = _random_state(memory).apply(lambda t: t.requires_grad_())
    z, tau = _inputs()
    auto = torch.autograd.grad(memory.write_loss(state, z, tau).sum(), [state[k] for k in FAST_STATE_FIELDS])
    closed = write_loss_grad(*(state[k] for k in FAST_STATE_FIELDS), *memory._write_terms(z, tau))
    for a, c in zip(auto, closed, strict=True):
        assert ((c - a).norm() / a.norm()) < 1e-5


def test_read_is_eq2():
    memory = _perturbed(SharedMemory(CFG))
    state = _random_state(memory)
    h = torch.randn(C, B, N, CFG.width)
    for j in range(CFG.num_sites):
        q = memory.query_proj[j](F.layer_norm(h, (CFG.width,)))  # [C, B, N, M]
        expected = h + torch.tanh(memory.read_gate[j]) * memory.out_proj[j](_f(state, q))
        torch.testing.assert_close(memory.read(h, state, j), expected)


def test_shared_update_is_eq4_and_eq5():
    """W_{t+1} = W_t - η∇L_write with L_write written directly from Eq. 3-4, per env."""
    memory = _perturbed(SharedMemory(CFG)).double()
    state = _random_state(memory).apply(lambda t: t.double())
    z, tau = _inputs(torch.float64)
    nxt, expected = memory.update(state, z, tau), paper_update(memory, state, z, tau)
    for name in FAST_STATE_FIELDS:
        torch.testing.assert_close(nxt[name], expected[name])


def test_each_env_moves_by_its_own_loss():
    memory = _perturbed(SharedMemory(CFG))
    state = _random_state(memory)
    z, tau = _inputs()
    full = memory.update(state, z, tau)
    z2 = z.clone()
    z2[:, :, 1] = torch.randn_like(z2[:, :, 1])  # change env 1's features only
    changed = memory.update(state, z2, tau)
    for k in FAST_STATE_FIELDS:
        torch.testing.assert_close(changed[k][[0, 2]], full[k][[0, 2]])
        assert not torch.allclose(changed[k][1], full[k][1])


def test_layer_local_site_updates_only_from_its_own_features():
    memory = _perturbed(LayerLocalMemory(CFG))
    state = _random_state(memory)
    z, tau = _inputs()
    base = memory.update(state, z, tau)
    z2 = z.clone()
    z2[:, 1] = torch.randn_like(z2[:, 1])  # change site 1's features
    moved = memory.update(state, z2, tau)
    for k in FAST_STATE_FIELDS:
        assert state[k].shape[1] == CFG.num_sites
        torch.testing.assert_close(moved[k][:, [0, 2]], base[k][:, [0, 2]])
        assert not torch.allclose(moved[k][:, 1], base[k][:, 1])


def test_layer_local_reads_its_own_state():
    memory = _perturbed(LayerLocalMemory(CFG))
    state = _random_state(memory)
    h = torch.randn(B, N, CFG.width)
    out0 = memory.read(h, state, 0)
    state2 = state.clone()
    state2["w1"][:, 1] += 1.0  # touch site 1 only
    torch.testing.assert_close(memory.read(h, state2, 0), out0)
    assert not torch.allclose(memory.read(h, state2, 1), memory.read(h, state, 1))


def test_paper_state_sizes():
    cfg = preset("paper").memory
    assert SharedMemory(cfg).num_state_values == 262_912
    assert LayerLocalMemory(cfg).num_state_values == 2_103_296


def test_public_contract_names_and_shapes():
    m = SharedMemory(width=12, num_sites=3, memory_dim=5, memory_hidden=7)
    assert m.init_state["w1"].shape == (5, 7) and m.init_state["b1"].shape == (7,)
    assert m.init_state["w2"].shape == (7, 5) and m.init_state["b2"].shape == (5,)
    assert len(m.query_proj) == len(m.out_proj) == len(m.key_proj) == len(m.value_proj) == 3
    assert m.read_gate.shape == (3,) and m.site_logits.shape == (3,) and m.log_lr.shape == ()
    torch.testing.assert_close(m.read_gate, torch.full((3,), 0.1))
    g = m.flow_gate(torch.rand(2, 3, 4))
    assert g.shape == (2, 3, 4) and bool(((g > 0) & (g < 1)).all())
    with pytest.raises(ValueError, match="memory_hidden"):
        SharedMemory(width=12, num_sites=3, memory_dim=5)


def test_no_memory_has_no_state_and_no_parameters():
    m = NoMemory(CFG)
    assert list(m.parameters()) == [] and m.state_shapes() == {} and m.num_state_values == 0
    h = torch.randn(B, N, CFG.width)
    assert m.read(h, m.initial_state(B), 0) is h
    assert m.initial_state(B).is_empty()


def test_reset_restores_w0_only_where_masked():
    memory = _perturbed(SharedMemory(CFG))
    state = _random_state(memory)
    out = memory.reset(state, torch.tensor([True, False, True]))
    for k in FAST_STATE_FIELDS:
        torch.testing.assert_close(out[k][0], memory.init_state[k].detach())
        torch.testing.assert_close(out[k][1], state[k][1])


def test_guard_raises_naming_the_env():
    memory = SharedMemory(CFG)
    state = _random_state(memory)
    z, tau = _inputs()
    z[:, :, 2] = float("nan")
    with pytest.raises(MemoryDivergenceError, match=r"\[2\]"):
        memory.update(state, z, tau)


def test_guard_resets_and_counts_when_configured():
    cfg = MemoryConfig(width=12, num_sites=3, memory_dim=5, memory_hidden=7, on_divergence="reset")
    memory = SharedMemory(cfg)
    state = _random_state(memory)
    z, tau = _inputs()
    z[:, :, 1] = float("nan")
    out = memory.update(state, z, tau)
    torch.testing.assert_close(out["w1"][1], memory.init_state["w1"].detach())
    assert torch.isfinite(out["w1"]).all() and memory.num_guard_resets == 1


def test_guard_catches_drift():
    cfg = MemoryConfig(width=12, num_sites=3, memory_dim=5, memory_hidden=7, max_drift_ratio=1e-6)
    memory = _perturbed(SharedMemory(cfg))
    z, tau = _inputs()
    with pytest.raises(MemoryDivergenceError, match="drifted"):
        memory.update(memory.initial_state(B), z, tau)


def test_state_and_step_stay_fp32_under_autocast():
    memory = _perturbed(SharedMemory(CFG))
    z, tau = _inputs()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = memory.update(memory.initial_state(B), z.bfloat16(), tau)
    assert all(out[k].dtype == torch.float32 for k in FAST_STATE_FIELDS)
    ref = memory.update(memory.initial_state(B), z.bfloat16().float(), tau)
    torch.testing.assert_close(out["w1"], ref["w1"])


def test_build_memory_rejects_unknown_kind():
    with pytest.raises(ValueError, match=r"'recurrent'.*layer_local"):
        build_memory("recurrent", CFG)


def test_drift_is_the_per_env_distance_from_w0():
    memory = _perturbed(LayerLocalMemory(CFG))
    state = _random_state(memory)
    expected = torch.sqrt(sum((state[k] - memory.init_state[k].detach()).pow(2).flatten(1).sum(-1)
                              for k in FAST_STATE_FIELDS))
    torch.testing.assert_close(memory.drift(state), expected)
    assert memory.drift(memory.initial_state(B)).abs().max() == 0
