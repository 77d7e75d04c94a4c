"""SequentialFlowMatchingLoss (Algorithm 1): parity with step-by-step calls, normalisation, gradients."""

import pytest
import torch
from tensordict import TensorDict
from torch import nn

import recast_rl.objectives as objectives
from recast_rl import keys
from recast_rl.benchmarks.recall_data import ACTION_DIM, TASK_STATE_DIM, make_windows, random_windows
from recast_rl.model import flow
from recast_rl.model.action_expert import euler_chunk, sample_chunk
from recast_rl.model.memory import SharedMemory
from recast_rl.objectives import SequentialFlowMatchingLoss, unroll
from recast_rl.policy import RecastPolicy

H = 4  # the tiny preset's chunk size


def _policy(memory="shared", seed=0):
    torch.manual_seed(seed)
    policy = RecastPolicy.from_preset("tiny", memory, action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM)
    with torch.no_grad():  # move every parameter off its init (zero adaLN, zero biases) so every path is active
        for p in policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
        policy.normalizer.set_statistics("action", torch.tensor([0.3, -0.2]), torch.tensor([2.0, 0.5]))
    return policy


def _windows(batch=2, window=3, seed=1, instructions=None):
    windows = random_windows(batch, window, H, torch.Generator().manual_seed(seed))
    if instructions:
        windows = make_windows(windows[keys.TASK_STATE], windows[keys.ACTION_CHUNK], instructions=instructions)
    return windows


def _loss(policy, **kwargs):
    return SequentialFlowMatchingLoss(policy, generator=torch.Generator().manual_seed(7), **kwargs)


def _single_frame_loss(policy, frame, noise, tau, state):
    """Plain flow matching on one frame [B], written out: mean over R, B of ‖v - u*‖² / (H·d_a)."""
    clean = policy.normalizer.normalize("action", frame[keys.ACTION_CHUNK])  # [B, H, d_a]
    actions_tau = (1 - tau[..., None, None]) * noise + tau[..., None, None] * clean
    v, _ = policy.velocity(frame, actions_tau, tau, state)
    return (v - (clean - noise)).pow(2).mean()


def test_matched_base_window_loss_is_the_mean_of_single_frame_losses():
    policy = _policy("none")
    windows = _windows(batch=3, window=4)
    loss = _loss(policy, replicas=3)
    steps = loss.unroll(windows)
    loss.generator.manual_seed(7)  # the same draws again
    out = loss(windows)
    singles = [_single_frame_loss(policy, windows[:, t], s.noise, s.tau, TensorDict({}, [3]))
               for t, s in enumerate(steps)]
    torch.testing.assert_close(out["loss_flow"], torch.stack(singles).mean(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["loss_per_frame"], torch.stack(singles).detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["loss_last_frame"], singles[-1].detach(), rtol=1e-5, atol=1e-6)
    assert not out["loss_per_frame"].requires_grad and out["loss_flow"].requires_grad


@pytest.mark.parametrize("memory", ["shared", "layer_local"])
@pytest.mark.parametrize("write_source", ["noised", "generated"])
def test_per_frame_predictions_equal_step_by_step_velocity_calls(memory, write_source):
    """Teacher-forced parity, one window at a time (two windows with different instructions)."""
    policy = _policy(memory)
    windows = _windows(batch=2, window=3, instructions=["press the red button", "stack the cube"])
    steps = _loss(policy, replicas=2, write_source=write_source).unroll(windows)
    for b in range(2):
        window = windows[b:b + 1]
        state = policy.memory.initial_state(1)
        for t, step in enumerate(steps):
            frame = window[:, t]
            v, z = policy.velocity(frame, step.actions_tau[:, b:b + 1], step.tau[:, b:b + 1], state)
            torch.testing.assert_close(step.velocity[:, b:b + 1], v, rtol=1e-5, atol=1e-5)
            for name in keys.FAST_STATE_FIELDS:
                torch.testing.assert_close(step.state[name][b:b + 1], state[name], rtol=1e-5, atol=1e-6)
            if write_source == "generated" and t < len(steps) - 1:
                _, state = sample_chunk(policy.expert, policy.memory, policy.encode(frame),
                                        step.generation_noise[b:b + 1], state, policy.config.num_flow_steps)
            else:
                state = policy.memory.update(state, z, step.tau[:, b:b + 1])
    # the states really move, so the parity above is not the trivial W_t = W_0
    assert not torch.allclose(steps[-1].state["w1"], steps[0].state["w1"], atol=1e-4)
    assert (steps[-1].generation_noise is None) and ((steps[0].generation_noise is None) == (write_source == "noised"))


def _memory_parameters(policy):
    return {name: p for name, p in policy.memory.named_parameters()}


@pytest.mark.parametrize("memory", ["shared", "layer_local"])
@pytest.mark.parametrize("write_source", ["noised", "generated"])
def test_every_memory_parameter_gets_a_gradient(memory, write_source):
    policy = _policy(memory)
    out = _loss(policy, replicas=2, write_source=write_source)(_windows(batch=2, window=3))
    out["loss_flow"].backward()
    params = _memory_parameters(policy)
    assert {"init_state.w1", "read_gate", "log_lr", "key_proj.0.weight", "value_proj.1.weight"} <= set(params)
    assert memory == "layer_local" or "site_logits" in params
    for name, p in params.items():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"no gradient reaches memory.{name}"
    for name, p in policy.expert.named_parameters():  # the action objective trains the DiT too
        assert p.grad is not None, f"no gradient reaches expert.{name}"


def test_without_a_previous_update_the_write_path_gets_no_gradient():
    """T=1: no update happens, so the key/value projections, gate, site weights and step size get no gradient."""
    policy = _policy("shared")
    _loss(policy, replicas=2)(_windows(batch=2, window=1))["loss_flow"].backward()
    params = _memory_parameters(policy)
    for name in ("key_proj.0.weight", "value_proj.0.weight", "log_lr", "site_logits", "flow_gate.net.0.weight"):
        assert params[name].grad is None, name
    assert params["init_state.w1"].grad.abs().sum() > 0 and params["read_gate"].grad.abs().sum() > 0


@pytest.mark.parametrize("memory", ["shared", "layer_local", "none"])
def test_single_frame_window_is_plain_flow_matching(memory):
    policy = _policy(memory)
    windows = _windows(batch=3, window=1)
    loss = _loss(policy, replicas=4)
    (step,) = loss.unroll(windows)
    loss.generator.manual_seed(7)
    expected = _single_frame_loss(policy, windows[:, 0], step.noise, step.tau, policy.memory.initial_state(3))
    torch.testing.assert_close(loss(windows)["loss_flow"], expected, rtol=1e-5, atol=1e-6)
    # the draws follow the paper's schedule: τ = (s - min(b, s)) / s in [0, 1], ε standard normal
    assert step.tau.shape == (4, 3) and step.tau.min() >= 0 and step.tau.max() <= 1
    assert step.noise.shape == (4, 3, H, ACTION_DIM)


def test_padded_entries_are_left_out_and_each_frame_is_normalised_by_its_valid_entries():
    policy = _policy("shared")
    windows = _windows(batch=2, window=4)
    chunk_mask = windows[keys.ACTION_CHUNK_MASK].clone()
    chunk_mask[0, 1, 2:] = False  # window 0, frame 1: 2 of 4 actions valid
    window_mask = torch.tensor([[True, True, True, True], [True, True, False, False]])  # window 1 ends early
    masked = make_windows(windows[keys.TASK_STATE], windows[keys.ACTION_CHUNK], chunk_mask=chunk_mask,
                          window_mask=window_mask)
    loss = _loss(policy, replicas=2)
    out = loss(masked)
    loss.generator.manual_seed(7)
    steps = loss.unroll(masked)
    # padded window positions form the window's tail: whatever they hold changes nothing (same draws)
    junk = masked[keys.ACTION_CHUNK].clone()
    junk[1, 2:] = 1e3
    garbled = make_windows(windows[keys.TASK_STATE] + 50 * ~window_mask[..., None], junk, chunk_mask=chunk_mask,
                           window_mask=window_mask)
    loss.generator.manual_seed(7)
    torch.testing.assert_close(loss(garbled)["loss_flow"], out["loss_flow"])
    # the expected value, written out entry by entry
    per_frame = {}
    for t, s in enumerate(steps):
        for b in range(2):
            if not window_mask[b, t]:
                continue
            valid = chunk_mask[b, t]  # [H]
            err = (s.velocity[:, b] - s.target[:, b]).pow(2)[:, valid]  # [R, h_valid, d_a]
            per_frame[(t, b)] = err.sum((-1, -2)) / (int(valid.sum()) * ACTION_DIM)  # [R]
    expected = torch.stack([v.mean() for v in per_frame.values()]).mean()
    torch.testing.assert_close(out["loss_flow"], expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["loss_per_frame"][1], (per_frame[(1, 0)].mean() + per_frame[(1, 1)].mean()).detach()
                               / 2, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["loss_last_frame"], per_frame[(3, 0)].mean().detach(), rtol=1e-5, atol=1e-6)
    # a position where no window is valid reports NaN, never a made-up number
    tail = make_windows(windows[keys.TASK_STATE], windows[keys.ACTION_CHUNK],
                        window_mask=torch.tensor([[True, True, False, False]] * 2))
    assert torch.isnan(loss(tail)["loss_last_frame"])


@pytest.mark.parametrize("write_source", ["noised", "generated"])
def test_trailing_positions_padded_everywhere_are_not_unrolled(write_source):
    """Windows whose last positions are padded in every window: the unroll stops after the last valid one,
    and loss and per-frame losses equal those of the same windows cut there (NaN on the cut positions)."""
    policy = _policy("shared")
    windows = _windows(batch=2, window=5)
    window_mask = torch.tensor([[True, True, True, False, False], [True, True, False, False, False]])
    padded = make_windows(windows[keys.TASK_STATE], windows[keys.ACTION_CHUNK], window_mask=window_mask)
    cut = make_windows(windows[keys.TASK_STATE][:, :3], windows[keys.ACTION_CHUNK][:, :3],
                       window_mask=window_mask[:, :3])
    loss = _loss(policy, replicas=2, write_source=write_source)
    assert len(loss.unroll(padded)) == 3
    loss.generator.manual_seed(7)
    out = loss(padded)
    loss.generator.manual_seed(7)
    reference = loss(cut)
    torch.testing.assert_close(out["loss_flow"], reference["loss_flow"], rtol=0, atol=0)
    torch.testing.assert_close(out["loss_per_frame"][:3], reference["loss_per_frame"], rtol=0, atol=0)
    assert out["loss_per_frame"].shape == (5,) and torch.isnan(out["loss_per_frame"][3:]).all()


def test_burn_in_positions_advance_the_state_without_loss_or_graph():
    policy = _policy("shared")
    windows = _windows(batch=2, window=3)
    out = _loss(policy, replicas=2, burn_in=1)(windows)
    torch.testing.assert_close(out["loss_flow"], out["loss_per_frame"][1:].mean(), rtol=1e-5, atol=1e-6)
    out["loss_flow"].backward()
    params = _memory_parameters(policy)
    assert params["init_state.w1"].grad is None  # W_0 only reaches later frames through the burn-in update
    assert params["key_proj.0.weight"].grad.abs().sum() > 0  # the update after frame 1 keeps its graph
    reference = _loss(policy, replicas=2)(windows)  # without burn-in the first frame's loss differs nowhere
    torch.testing.assert_close(out["loss_per_frame"], reference["loss_per_frame"], rtol=1e-5, atol=1e-6)


def test_bad_windows_and_options_are_refused_with_the_field_named():
    policy = _policy("shared")
    windows = _windows(batch=2, window=3)
    with pytest.raises(ValueError, match="burn_in=3"):
        _loss(policy, burn_in=3)(windows)
    with pytest.raises(ValueError, match="replicas"):
        SequentialFlowMatchingLoss(policy, replicas=0)
    with pytest.raises(ValueError, match="write_source"):
        SequentialFlowMatchingLoss(policy, write_source="teacher")
    with pytest.raises(ValueError, match=r"\[B, T\]"):
        _loss(policy)(windows[:, 0])
    with pytest.raises(KeyError, match="collector"):
        _loss(policy)(windows.exclude(keys.WINDOW_MASK))
    wrong = make_windows(windows[keys.TASK_STATE], windows[keys.ACTION_CHUNK][..., :1])
    with pytest.raises(ValueError, match=r"action_chunk.*action_dim d_a=2"):
        _loss(policy)(wrong)
    padded = make_windows(windows[keys.TASK_STATE], windows[keys.ACTION_CHUNK],
                          window_mask=torch.zeros(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="no valid frame"):
        _loss(policy)(padded)


class _TwoUpdates(nn.Module):
    """Two consecutive updates from W_0, as the unroll chains them (for gradcheck)."""

    def __init__(self, memory: SharedMemory) -> None:
        super().__init__()
        self.memory = memory

    def forward(self, features: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        state = self.memory.initial_state(features.shape[3])
        for t in range(features.shape[0]):
            state = self.memory.update(state, features[t], tau[t])
        return torch.cat([state[name].flatten() for name in keys.FAST_STATE_FIELDS])


def test_gradcheck_of_two_unrolled_updates_in_float64():
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", "shared", action_dim=ACTION_DIM, memory_dim=3, memory_hidden=4)
    memory = policy.memory.double()
    module = _TwoUpdates(memory)
    features = torch.randn(2, 2, 2, 1, 2, policy.config.expert.width, dtype=torch.float64)  # [T, C, J, B, N, D]
    tau = torch.rand(2, 2, 1, dtype=torch.float64)  # [T, C, B]
    names = ["init_state.w1", "init_state.b1", "init_state.w2", "init_state.b2", "log_lr", "site_logits",
             "key_proj.0.weight", "value_proj.1.bias", "flow_gate.net.2.bias"]
    with torch.no_grad():  # a larger step, so the second update depends visibly on the first
        memory.log_lr.fill_(1.0)
    params = dict(module.memory.named_parameters())
    inputs = tuple(params[n].detach().clone().requires_grad_(True) for n in names)

    def unrolled(*values):
        overrides = {f"memory.{n}": v for n, v in zip(names, values, strict=True)}
        return torch.func.functional_call(module, overrides, (features, tau))

    assert torch.autograd.gradcheck(unrolled, inputs, eps=1e-6, atol=1e-5)


def test_compile_step_is_refused_unless_a_bool():
    with pytest.raises(ValueError, match="compile_step"):
        SequentialFlowMatchingLoss(_policy("shared"), compile_step=1)


@pytest.mark.slow  # inductor compiles the expert forward and the memory step with their backward: ~1 min per kind
@pytest.mark.parametrize(("memory", "flavour"), [("shared", "fast"), ("layer_local", "paper")])
def test_compiled_step_gives_the_eager_loss_and_gradients(memory, flavour):
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", memory, action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                      memory_flavour=flavour)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    windows = _windows(batch=2, window=3)
    results = []
    for compiled in (False, True):
        policy.zero_grad(set_to_none=True)
        loss = _loss(policy, replicas=2, compile_step=compiled)
        steps = loss.unroll(windows)
        loss.generator.manual_seed(7)
        out = loss(windows)
        out["loss_flow"].backward()
        results.append((out["loss_flow"].detach(), [s.state.to_dict() for s in steps],
                        [p.grad.clone() for p in policy.parameters() if p.grad is not None]))
    (eager_loss, eager_states, eager_grads), (compiled_loss, compiled_states, compiled_grads) = results
    torch.testing.assert_close(compiled_loss, eager_loss, rtol=1e-5, atol=1e-6)
    for got, want in zip(compiled_states, eager_states, strict=True):  # W_t at every position
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    assert len(compiled_grads) == len(eager_grads) > 0
    for got, want in zip(compiled_grads, eager_grads, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("write_source", ["noised", "generated"])
def test_write_repeats_apply_each_position_write_r_times(write_source, monkeypatch):
    """W_{t+1} = the update applied r_t times to W_t with the position's own write features, r_t the drawn count."""
    draw, drawn = objectives._draw_repeats, []

    def recorded(most, device, generator):
        drawn.append(draw(most, device, generator))
        return drawn[-1]

    monkeypatch.setattr(objectives, "_draw_repeats", recorded)
    policy, windows = _policy(), _windows(batch=2, window=4)
    steps = _loss(policy, replicas=2, write_source=write_source, write_repeats=3).unroll(windows)
    assert len(drawn) == 3 and all(1 <= r <= 3 for r in drawn) and max(drawn) > 1  # 1, 3, 1 (noised); 3, 1, 3
    state = policy.memory.initial_state(2)
    for t, step in enumerate(steps):
        frame = windows[:, t]
        for name in keys.FAST_STATE_FIELDS:
            torch.testing.assert_close(step.state[name], state[name], rtol=1e-5, atol=1e-6)
        if t == len(steps) - 1:
            break
        if write_source == "generated":
            _, z, write_tau = euler_chunk(policy.expert, policy.memory, policy.encode(frame), step.generation_noise,
                                          state, policy.config.num_flow_steps)
        else:
            _, z = policy.velocity(frame, step.actions_tau, step.tau, state)
            write_tau = step.tau
        for _ in range(drawn[t]):
            state = policy.memory.update(state, z, write_tau)


def test_write_repeats_of_one_draws_nothing_more_and_bad_values_are_refused():
    """``write_repeats=1`` leaves the generator where the documented draws leave it (the plain unroll); N > 1
    draws r at every write; 0, negatives, non-integers and bools are refused by the loss and by ``unroll``."""
    policy, windows = _policy(), _windows(batch=2, window=3)
    replay = torch.Generator().manual_seed(7)
    for _ in range(3):  # per position: τ [R, B], then ε [R, B, H, d_a]; noised writes draw nothing else
        flow.sample_flow_time((4, 2), generator=replay)
        torch.randn(4, 2, H, ACTION_DIM, generator=replay)
    once = _loss(policy, write_repeats=1)
    once.unroll(windows)
    assert torch.equal(once.generator.get_state(), replay.get_state())
    repeated = _loss(policy, write_repeats=2)
    repeated.unroll(windows)
    assert not torch.equal(repeated.generator.get_state(), replay.get_state())  # r drawn at the two writes
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match=f"write_repeats={bad!r}"):
            SequentialFlowMatchingLoss(policy, write_repeats=bad)
        with pytest.raises(ValueError, match=f"write_repeats={bad!r}"):
            unroll(policy, windows, replicas=1, write_repeats=bad)


def _next_press_windows(batch=2, window=3):
    """Windows with the labels the next-press loss reads: instruction ids and the progress per frame."""
    windows = _windows(batch, window)
    windows.set(keys.INSTRUCTION_ID, torch.tensor([[0] * window, [1] * window])[:batch])
    progress = torch.tensor([[0, 1, 2], [0, 0, 1]])[:batch, :window, None]  # [B, T, 1]
    windows.set(keys.PROGRESS, progress)
    return windows


#: instruction 0 names orange, blue, blue (classes 0, 1, 1, then done = 3); instruction 1 no program
NEXT_PRESS_TABLE = torch.tensor([[0, 1, 1, 3, 3], [-100] * 5])


@pytest.mark.parametrize("memory", ["shared", "none"])
def test_next_press_loss_is_the_heads_cross_entropy_on_each_frames_next_press(memory):
    """loss_next_press is the head's cross-entropy on the slots the unroll returns, labelled by
    (instruction id, progress) through the table; frames without a program and padded frames add nothing,
    and loss_flow grows by exactly λ times it."""
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", memory, action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                      next_press_classes=4)
    windows = _next_press_windows()
    windows[keys.WINDOW_MASK][0, 2] = False  # its label (blue) must not count
    plain = _loss(policy)(windows)
    weighted = _loss(policy, next_press_weight=0.5, next_press_table=NEXT_PRESS_TABLE)
    out = weighted(windows)
    steps = _loss(policy).unroll(windows)
    logits = torch.stack([policy.next_press_head(s.slots) for s in steps[:2]], dim=2)[:, 0]  # [R, 2, C]: window 0
    expected = nn.functional.cross_entropy(logits.flatten(0, 1), torch.tensor([0, 1]).repeat(logits.shape[0]))
    torch.testing.assert_close(out["loss_next_press"], expected)
    torch.testing.assert_close(out["loss_flow"], plain["loss_flow"] + 0.5 * expected)
    out["loss_flow"].backward()
    assert policy.next_press_head.weight.grad.abs().sum() > 0
    assert policy.encoder.word_embed.weight.grad.abs().sum() > 0  # the context the slots attend to learns too


def test_next_press_loss_is_refused_without_its_head_its_table_or_its_labels():
    policy = RecastPolicy.from_preset("tiny", "shared", action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM)
    with pytest.raises(ValueError, match="needs the policy's next-press head"):
        _loss(policy, next_press_weight=1.0, next_press_table=NEXT_PRESS_TABLE)
    with pytest.raises(ValueError, match=r"next_press_weight=-1.0 is invalid"):
        _loss(policy, next_press_weight=-1.0)
    headed = RecastPolicy.from_preset("tiny", "shared", action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                      next_press_classes=4)
    with pytest.raises(ValueError, match="needs next_press_table"):
        _loss(headed, next_press_weight=1.0)
    with pytest.raises(ValueError, match=r"next_press_table=\[7\] is invalid"):
        _loss(headed, next_press_weight=1.0, next_press_table=torch.tensor([[0, 7]]))
    windows = _next_press_windows()
    del windows[keys.PROGRESS]
    with pytest.raises(KeyError, match="collect the store again"):
        _loss(headed, next_press_weight=1.0, next_press_table=NEXT_PRESS_TABLE)(windows)


@pytest.mark.parametrize("write_source", ["noised", "generated"])
def test_reset_each_call_reads_w0_everywhere_with_the_full_unrolls_draws(write_source):
    """Every position reads W_0, the τ, ε and generation noise equal the full unroll's under the same seed, and
    the memory's effect shows as a loss difference after the first position (none for Matched Base)."""
    windows = _windows(batch=2, window=4)
    for memory in ("shared", "none"):
        policy = _policy(memory)
        full, reset = (unroll(policy, windows, replicas=2, write_source=write_source, write_repeats=2,
                              generator=torch.Generator().manual_seed(3), reset_each_call=flag)
                       for flag in (False, True))
        initial = policy.memory.initial_state(2)
        for f, r in zip(full, reset, strict=True):
            torch.testing.assert_close(r.tau, f.tau, rtol=0, atol=0)
            torch.testing.assert_close(r.noise, f.noise, rtol=0, atol=0)
            if write_source == "generated" and f.generation_noise is not None:
                torch.testing.assert_close(r.generation_noise, f.generation_noise, rtol=0, atol=0)
            for name in keys.FAST_STATE_FIELDS if policy.memory.has_state else ():
                torch.testing.assert_close(r.state[name], initial[name], rtol=0, atol=0)
        gaps = [(f.velocity - r.velocity).abs().max().item() for f, r in zip(full, reset, strict=True)]
        assert gaps[0] == 0
        if memory == "shared":
            assert min(gaps[1:]) > 1e-4
        else:
            assert max(gaps) == 0
    with pytest.raises(ValueError, match="reset_each_call='yes'"):
        unroll(_policy(), windows, replicas=1, reset_each_call="yes")
