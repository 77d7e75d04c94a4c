"""``compile_step`` on varied data: one context shape for every batch, masked padding, no recompilation."""

import pytest
import torch
from torch._dynamo.utils import counters

from recast_rl import keys
from recast_rl.benchmarks.recall_data import ACTION_DIM, TASK_STATE_DIM, make_windows
from recast_rl.model.action_expert import ContextCache
from recast_rl.model.compiled import CONTEXT_BUCKET, static_context, static_context_length
from recast_rl.objectives import SequentialFlowMatchingLoss, _frame_contexts
from recast_rl.policy import RecastPolicy

H = 4  # the tiny preset's chunk size
# instructions of 2 to 15 tokens (start token included): every batch below pads to another length
SHORT, LONG = "press red", "press red once, then blue twice, then green once"


def _policy(memory: str = "shared", flavour: str = "fast") -> RecastPolicy:
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", memory, action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                      memory_flavour=flavour)
    with torch.no_grad():  # off the zero init (adaLN, biases) so every path is active
        for p in policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return policy


def _windows(instructions: list[str], lengths: list[int], window: int, seed: int):
    """Windows [B, T] of the given instructions whose episodes end after ``lengths`` calls (the rest padded)."""
    gen = torch.Generator().manual_seed(seed)
    batch = len(instructions)
    task_state = torch.randn(batch, window, TASK_STATE_DIM, generator=gen)
    chunk = torch.randn(batch, window, H, ACTION_DIM, generator=gen)
    window_mask = torch.arange(window)[None, :] < torch.tensor(lengths)[:, None]  # [B, T]
    return make_windows(task_state, chunk, instructions=instructions, window_mask=window_mask)


# (instructions, episode lengths): the batch's longest instruction and the unroll length both change
VARIED = [
    ([SHORT, LONG, "press blue twice"], [5, 3, 2]),
    ([SHORT, SHORT, SHORT], [2, 2, 1]),
    (["press green once, then red once", SHORT, "press blue twice"], [5, 5, 5]),
    ([LONG, LONG, SHORT], [1, 4, 3]),
]


def _step(policy: RecastPolicy, windows, compiled: bool) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """One loss and backward with fixed draws: loss_flow and every parameter's gradient."""
    policy.zero_grad(set_to_none=True)
    loss = SequentialFlowMatchingLoss(policy, replicas=2, generator=torch.Generator().manual_seed(7),
                                      compile_step=compiled)
    out = loss(windows)
    out["loss_flow"].backward()
    return out["loss_flow"].detach(), [p.grad.clone() for p in policy.parameters() if p.grad is not None]


def test_static_context_pads_with_masked_tokens_the_cross_attention_ignores():
    policy = _policy()
    windows = _windows([SHORT, LONG], [3, 3], window=3, seed=1)
    context = _frame_contexts(policy.encode(windows.reshape(-1)), 3)[1]  # a strided view, as in the unroll
    length = context.mask.shape[1]
    padded = static_context(context, length + 7)
    assert padded.mask.shape == (2, length + 7) and not padded.mask[:, length:].any()
    assert all(k.is_contiguous() and k.shape[2] == length + 7 for k in (*padded.keys, *padded.values))
    gen = torch.Generator().manual_seed(3)
    actions = torch.randn(2, 2, H, ACTION_DIM, generator=gen)  # [C, B, H, d_a]
    tau = torch.rand(2, 2, generator=gen)
    state = policy.memory.initial_state(2)
    want = policy.expert(actions, tau, context, policy.memory, state)
    got = policy.expert(actions, tau, padded, policy.memory, state)
    for g, w in zip(got, want, strict=True):  # velocity and write features
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-5)
    attended = ContextCache(keys=padded.keys, values=padded.values, mask=torch.ones_like(padded.mask))
    velocity, _ = policy.expert(actions, tau, attended, policy.memory, state)
    assert not torch.allclose(velocity, want[0], rtol=1e-4, atol=1e-5)  # the padding, attended, would show


def test_static_context_length_is_the_encoders_most_tokens_or_a_bucket():
    policy = _policy()
    longest = policy.encoder.max_tokens()
    assert longest == policy.encoder.num_tokens(policy.encoder.max_instruction_len)
    assert static_context_length(3, longest) == static_context_length(longest, longest) == longest
    assert static_context_length(3, None) == CONTEXT_BUCKET
    assert static_context_length(CONTEXT_BUCKET + 1, None) == 2 * CONTEXT_BUCKET
    with pytest.raises(ValueError, match=f"context length {longest + 1}"):
        static_context_length(longest + 1, longest)


def test_static_context_refuses_a_shorter_length():
    policy = _policy()
    context = policy.encode(_windows([LONG], [1], window=1, seed=0)[:, 0])
    with pytest.raises(ValueError, match="length=2 is shorter"):
        static_context(context, 2)


@pytest.mark.slow  # inductor compiles the tiny expert forward and memory step with their backward: ~1 min
def test_compiled_step_does_not_recompile_on_varied_instructions_and_episode_lengths():
    """After one warm-up step, batches of other instruction lengths and unroll lengths compile nothing, and
    every compiled loss and gradient is the eager one."""
    torch._dynamo.reset()  # graphs other tests compiled would hide this test's own
    policy = _policy()
    graphs = []
    for instructions, lengths in VARIED:
        windows = _windows(instructions, lengths, window=5, seed=len(graphs))
        assert windows.get(keys.WINDOW_MASK).sum(1).tolist() == lengths
        before = counters["stats"]["unique_graphs"]
        compiled_loss, compiled_grads = _step(policy, windows, compiled=True)
        graphs.append(counters["stats"]["unique_graphs"] - before)
        eager_loss, eager_grads = _step(policy, windows, compiled=False)
        torch.testing.assert_close(compiled_loss, eager_loss, rtol=1e-5, atol=1e-6)
        assert len(compiled_grads) == len(eager_grads) > 0
        for got, want in zip(compiled_grads, eager_grads, strict=True):
            torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)
    assert graphs[0] > 0, "the warm-up step compiled nothing: the step did not go through torch.compile"
    assert graphs[1:] == [0] * (len(VARIED) - 1), f"graphs compiled per step after the warm-up: {graphs}"
