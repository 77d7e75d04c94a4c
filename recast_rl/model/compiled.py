"""The model's pieces through ``torch.compile`` (inductor), each built once per process.

Off by default everywhere: the training loss's ``compile_step`` and the
policy's ``compile_call`` select them. Each compiles once per batch shape and module
(``dynamic=False``: the shapes of a training run or a deployment are fixed) and pays that compilation
at its first call: for the training step at the ``demo`` preset about 70-110 s on a CPU core, with a
warm or cold inductor cache (docs/experiments/policy_cost.md, "Compiling the training step"). Only tensor arithmetic
goes through them: the memory's guard and the input checks stay eager at their callers.

A static graph would also compile again for every new context length L (instructions are padded to the
longest in the batch) and every new stride of the context views (one per unroll length), so the training
step pads each position's context to one fixed length, contiguous (``static_context``): masked tokens, which
the expert's cross-attention gives zero weight, so the losses are the eager ones to float tolerance.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import Tensor

from recast_rl.model.action_expert import ActionExpert, ContextCache, Memory, euler_chunk
from recast_rl.model.memory import FastState, state_fields


def dense_fields(fields: FastState) -> FastState:
    """The state's fields as contiguous tensors: W_0 is expanded over the batch, and a compiled graph
    specialises on strides (an expanded W_0 and a dense W_t would compile twice)."""
    return tuple(f.contiguous() for f in fields)


CONTEXT_BUCKET = 16
"""Where the encoder sets no most context tokens, a compiled step pads L up to a multiple of this."""


def static_context_length(length: int, longest: int | None) -> int:
    """The context length a compiled step pads L = ``length`` to: ``longest`` (the encoder's most tokens,
    ``VisionLanguageEncoder.max_tokens``) where it has one, else L rounded up to a multiple of
    ``CONTEXT_BUCKET`` (a few graphs instead of one per L)."""
    if longest is None:
        return -(-length // CONTEXT_BUCKET) * CONTEXT_BUCKET
    if length > longest:
        raise ValueError(f"context length {length} is more than the encoder's most tokens {longest}")
    return longest


def static_context(context: ContextCache, length: int) -> ContextCache:
    """``context`` padded with masked tokens to ``length`` >= L, every tensor dense: keys, values
    [B, heads, L', head_dim] (zeros past L), mask [B, L'] (False past L)."""
    extra = length - context.mask.shape[1]
    if extra < 0:
        raise ValueError(f"length={length} is shorter than the context's {context.mask.shape[1]} tokens")
    return ContextCache(keys=[F.pad(k, (0, 0, 0, extra)).contiguous() for k in context.keys],
                        values=[F.pad(v, (0, 0, 0, extra)).contiguous() for v in context.values],
                        mask=F.pad(context.mask, (0, extra), value=False).contiguous())


def expert_forward(expert: ActionExpert, memory: Memory, actions_tau: Tensor, tau: Tensor, context: ContextCache,
                   fields: FastState) -> tuple[Tensor, Tensor]:
    """One forward: velocity [C, B, H, d_a] and write features [C, J, B, N, D] (``ActionExpert.forward``)."""
    return expert(actions_tau, tau, context, memory, fields)


def memory_step(memory: Memory, fields: FastState, write_features: Tensor, tau: Tensor) -> FastState:
    """W_t's fields -> W_{t+1}'s (Eq. 5, ``memory.step_fields``; the caller adds the guard)."""
    return memory.step_fields(fields, write_features, tau)


@functools.cache
def compiled_position() -> tuple[Callable[..., tuple[Tensor, Tensor]], Callable[..., FastState]]:
    """``expert_forward`` and ``memory_step`` compiled, for the training loss's ``compile_step``.

    Two graphs, each with its compiled backward, instead of one per window position: the last position
    has no write, and generated writes step from the generation's features.
    """
    return torch.compile(expert_forward, dynamic=False), compiled_memory_step()


@functools.cache
def compiled_memory_step(mode: str | None = None) -> Callable[..., FastState]:
    """``memory_step`` compiled (training and the policy's ``compile_call`` share it); ``mode``: torch.compile's
    (None: the default; "reduce-overhead": CUDA graphs)."""
    return torch.compile(memory_step, dynamic=False, mode=mode)


@functools.cache
def compiled_euler_chunk(mode: str | None = None) -> Callable[..., tuple[Tensor, Tensor, Tensor]]:
    """``euler_chunk`` compiled: the K-step generation of a policy call or of generated writes."""
    return torch.compile(euler_chunk, dynamic=False, mode=mode)


def compiled_sample_chunk(expert: ActionExpert, memory: Memory, context: ContextCache, noise: Tensor,
                          state: TensorDict, num_steps: int, mode: str | None = None) -> tuple[Tensor, TensorDict]:
    """``sample_chunk`` (one deployment call) with its generation and memory step compiled, the checks
    and the guard eager: noise [B, H, d_a] -> chunk [B, H, d_a] (normalised), W_{t+1} [B]. ``mode``
    "reduce-overhead" replays CUDA graphs (each call marks a new step: its graphs may reuse the last call's
    outputs)."""
    if mode == "reduce-overhead":
        torch.compiler.cudagraph_mark_step_begin()
    fields = dense_fields(state_fields(state)) if memory.has_state else ()
    actions, features, taus = compiled_euler_chunk(mode)(expert, memory, context, noise, fields, num_steps)
    if not memory.has_state:
        return actions, state
    memory.check_step()
    next_fields = compiled_memory_step(mode)(memory, fields, features, taus)
    return actions, memory.guard(next_fields, state.batch_size, state.device)
