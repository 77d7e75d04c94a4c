"""Memory options (MemoryConfig.inner_norm ... weight_norm): closed form = autograd, paper path unchanged, bad input."""

import dataclasses
import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from recast_rl.config import MEMORY_FLAVOURS, MemoryConfig, preset
from recast_rl.keys import FAST_STATE_FIELDS
from recast_rl.model.fast_mlp import write_loss_grad
from recast_rl.model.memory import LayerLocalMemory, SharedMemory
from tests.support.memory_reference import paper_update

BASE = MemoryConfig(width=12, num_sites=3, memory_dim=5, memory_hidden=7)
C, B, N = 2, 3, 4
OPTIONS = {
    "inner_norm": dict(inner_norm=True),
    "key_norm_l2": dict(key_norm="l2"),
    "key_norm_rms": dict(key_norm="rms"),
    "bounded": dict(step_size="bounded", max_lr=0.7),
    "weight_norm": dict(weight_norm=True),
    "all": dict(inner_norm=True, key_norm="rms", step_size="bounded", max_lr=0.7, weight_norm=True),
}


def _memory(cls, **options):
    torch.manual_seed(0)
    memory = cls(dataclasses.replace(BASE, **options))
    torch.manual_seed(1)
    with torch.no_grad():  # off init, so no term vanishes (zero biases, equal logits, zero P^O)
        for p in memory.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return memory.double()


def _state(memory):
    torch.manual_seed(3)
    state = memory.initial_state(B)
    return TensorDict({k: (v + 0.1 * torch.randn_like(v)).detach() for k, v in state.items()}, [B])


def _inputs():
    torch.manual_seed(2)
    return (torch.randn(C, BASE.num_sites, B, N, BASE.width, dtype=torch.float64),
            torch.rand(C, B, dtype=torch.float64))


def _reference_update(memory, state, z, tau):
    """W - η·autograd-grad of memory.write_loss, then LaCT's column projection where weight_norm is on."""
    leaves = {k: state[k].clone().requires_grad_() for k in FAST_STATE_FIELDS}
    loss = memory.write_loss(TensorDict(leaves, [B]), z, tau).sum()
    grads = torch.autograd.grad(loss, list(leaves.values()), create_graph=True)
    eta = memory.step_size
    out = {}
    for (name, w), g in zip(leaves.items(), grads, strict=True):
        step = eta if eta.dim() == 0 else eta.view(1, -1, *([1] * (w.dim() - 2)))
        out[name] = w - step * g
    if memory.config.weight_norm:
        for name in ("w1", "w2"):
            w0 = memory.init_state[name]
            out[name] = out[name] / out[name].norm(dim=-2, keepdim=True) * w0.norm(dim=-2, keepdim=True)
    return out


@pytest.mark.parametrize("cls", [SharedMemory, LayerLocalMemory])
@pytest.mark.parametrize("option", sorted(OPTIONS))
def test_closed_form_step_and_meta_gradients_match_autograd(cls, option):
    memory = _memory(cls, **OPTIONS[option])
    state, (z, tau) = _state(memory), _inputs()
    closed = memory.update(state, z, tau)
    reference = _reference_update(memory, state, z, tau)
    for name in FAST_STATE_FIELDS:
        error = (closed[name] - reference[name]).norm() / reference[name].norm()
        assert error < 1e-5, (name, float(error))
    # meta-gradients: one probe of W_{t+1} differentiated into the slow parameters, both paths
    torch.manual_seed(4)
    probes = {name: torch.randn_like(reference[name]) for name in FAST_STATE_FIELDS}
    params = [memory.key_proj[0].weight, memory.value_proj[1].weight, memory.log_lr, memory.init_state["w1"]]
    via_closed = torch.autograd.grad(sum((probes[k] * closed[k]).sum() for k in FAST_STATE_FIELDS), params,
                                     allow_unused=True)
    via_auto = torch.autograd.grad(sum((probes[k] * reference[k]).sum() for k in FAST_STATE_FIELDS), params,
                                   allow_unused=True)
    for c, a in zip(via_closed, via_auto, strict=True):
        if a is None:  # W_0 enters only through the weight-norm targets, and the state here is given
            assert c is None
            continue
        assert float(a.abs().sum()) > 0
        assert (c - a).norm() / a.norm() < 1e-5


@pytest.mark.parametrize("inner_norm", [False, True])
def test_write_loss_grad_matches_autograd_directly(inner_norm):
    torch.manual_seed(5)
    shapes = {"w1": (3, 8, 16), "b1": (3, 16), "w2": (3, 16, 8), "b2": (3, 8)}
    w = {k: torch.randn(*s, dtype=torch.float64, requires_grad=True) for k, s in shapes.items()}
    keys, values = torch.randn(3, 6, 8, dtype=torch.float64), torch.randn(3, 6, 8, dtype=torch.float64)
    weights = torch.rand(3, 6, dtype=torch.float64)
    from recast_rl.model.fast_mlp import write_loss
    auto = torch.autograd.grad(write_loss(*w.values(), keys, values, weights, inner_norm).sum(), list(w.values()))
    closed = write_loss_grad(*w.values(), keys, values, weights, inner_norm)
    for a, c in zip(auto, closed, strict=True):
        torch.testing.assert_close(c, a, rtol=1e-10, atol=1e-12)


def test_every_option_off_is_the_paper_update_to_1e12():
    memory = _memory(SharedMemory)  # MemoryConfig defaults: every option off
    assert MEMORY_FLAVOURS["paper"] == {}
    state, (z, tau) = _state(memory), _inputs()
    nxt, expected = memory.update(state, z, tau), paper_update(memory, state, z, tau)
    for name in FAST_STATE_FIELDS:
        assert float((nxt[name] - expected[name]).detach().abs().max()) <= 1e-12


def test_inner_norm_read_is_residual_plus_layer_norm():
    memory = _memory(SharedMemory, inner_norm=True, key_norm="rms")
    state = _state(memory)
    h = torch.randn(C, B, N, BASE.width, dtype=torch.float64)
    q = F.rms_norm(memory.query_proj[1](F.layer_norm(h, (BASE.width,))), (BASE.memory_dim,))
    mlp = F.gelu(q @ state["w1"] + state["b1"][:, None]) @ state["w2"] + state["b2"][:, None]  # [C, B, N, M]
    expected = h + torch.tanh(memory.read_gate[1]) * memory.out_proj[1](q + F.layer_norm(mlp, (BASE.memory_dim,)))
    torch.testing.assert_close(memory.read(h, state, 1), expected)


def test_bounded_step_size_is_eta_max_sigmoid_rho_and_scaled():
    memory = _memory(SharedMemory, step_size="bounded", max_lr=0.8)
    torch.testing.assert_close(memory.step_size, 0.8 * torch.sigmoid(memory.log_lr))
    memory.step_scale = 0.25
    torch.testing.assert_close(memory.step_size, 0.2 * torch.sigmoid(memory.log_lr))


def test_weight_norm_keeps_every_column_at_its_init_norm():
    memory = _memory(SharedMemory, weight_norm=True, inner_norm=True)
    state, (z, tau) = _state(memory), _inputs()
    for _ in range(3):
        state = memory.update(state, z, tau)
    for name in ("w1", "w2"):
        torch.testing.assert_close(state[name].norm(dim=-2),
                                   memory.init_state[name].norm(dim=-2).expand_as(state[name].norm(dim=-2)))


def test_fast_flavour_reaches_the_preset():
    cfg = preset("small", memory_flavour="fast")
    for name, value in MEMORY_FLAVOURS["fast"].items():
        assert getattr(cfg.memory, name) == value
    assert preset("small", memory_flavour="fast", inner_norm=False).memory.inner_norm is False  # overrides win
    assert preset("paper").memory == preset("paper", memory_flavour="paper").memory


@pytest.mark.parametrize(("field", "value"), [
    ("key_norm", "layer"), ("step_size", "linear"), ("inner_norm", "yes"),
    ("weight_norm", 1), ("base_lr", -0.1), ("base_lr", math.inf), ("max_lr", 0.0), ("max_lr", math.nan),
])
def test_bad_option_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=rf"memory\.{field}="):
        dataclasses.replace(BASE, **{field: value})


def test_unknown_flavour_and_bad_step_scale_are_refused():
    with pytest.raises(ValueError, match="memory_flavour='quick'"):
        preset("small", memory_flavour="quick")
    memory = SharedMemory(BASE)
    for value in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="step_scale"):
            memory.step_scale = value


def test_weight_norm_refuses_a_zero_norm_init_column():
    memory = _memory(SharedMemory, weight_norm=True)
    with torch.no_grad():
        memory.init_state["w2"][:, 2] = 0.0
    state, (z, tau) = _state(memory), _inputs()
    with pytest.raises(ValueError, match=r"memory\.weight_norm.*init_state\['w2'\]"):
        memory.update(state, z, tau)

