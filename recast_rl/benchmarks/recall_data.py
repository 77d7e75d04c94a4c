"""The recall task's data: synthetic [B, T] windows shaped like ``DemoStore.window_sampler`` output (no env,
no store), and the cue-blind floor its losses are measured against.

Frames carry ``task_state`` [S] (a ±1 cue at frame 0 in the recall data), one instruction per
window, ``action_chunk`` [H, d_a] with its mask, the window mask and ``task_id``; no cameras and
no proprio (the policies built here are state-only).
"""

from __future__ import annotations

import torch
from tensordict import NonTensorStack, TensorDict

from recast_rl import keys
from recast_rl.model import flow

ACTION_DIM = 2
TASK_STATE_DIM = 1


def make_windows(task_state: torch.Tensor, action_chunk: torch.Tensor, *, instructions: list[str] | None = None,
                 chunk_mask: torch.Tensor | None = None, window_mask: torch.Tensor | None = None) -> TensorDict:
    """Windows [B, T] from task_state [B, T, S] and action_chunk [B, T, H, d_a] (masks default to all valid)."""
    batch, window = task_state.shape[:2]
    horizon = action_chunk.shape[2]
    texts = instructions or ["press the button"] * batch
    td = TensorDict({
        keys.TASK_STATE: task_state,
        keys.ACTION_CHUNK: action_chunk,
        keys.ACTION_CHUNK_MASK: (torch.ones(batch, window, horizon, dtype=torch.bool)
                                 if chunk_mask is None else chunk_mask),
        keys.WINDOW_MASK: torch.ones(batch, window, dtype=torch.bool) if window_mask is None else window_mask,
        keys.TASK_ID: torch.zeros(batch, window, dtype=torch.int64),
        keys.IS_INIT: torch.zeros(batch, window, 1, dtype=torch.bool),
    }, batch_size=[batch, window])
    td.set(keys.INSTRUCTION, NonTensorStack.from_list([[text] * window for text in texts]))
    return td


def random_windows(batch: int, window: int, horizon: int, generator: torch.Generator) -> TensorDict:
    """Windows whose task states and chunks are standard normal (for parity and gradient tests)."""
    task_state = torch.randn(batch, window, TASK_STATE_DIM, generator=generator)
    chunk = torch.randn(batch, window, horizon, ACTION_DIM, generator=generator)
    return make_windows(task_state, chunk)


def draw_cue(batch: int, generator: torch.Generator) -> torch.Tensor:
    """The recall cue, ±1 with equal odds: [B]."""
    return torch.randint(0, 2, (batch,), generator=generator).float() * 2 - 1


def cue_windows(batch: int, window: int, horizon: int, generator: torch.Generator, *, scale: float = 1.0,
                every_frame: bool = False) -> tuple[TensorDict, torch.Tensor]:
    """Recall data: task_state = ±1 cue at frame 0 and 0 afterwards.

    ``every_frame=False``: the last frame's chunk is ``scale * cue`` everywhere, earlier chunks are 0.
    ``every_frame=True``: every frame after frame 0 has chunk ``scale * cue`` (frame 0's is 0).
    Returns the windows and the cue [B].
    """
    cue = draw_cue(batch, generator)
    task_state = torch.zeros(batch, window, TASK_STATE_DIM)
    task_state[:, 0, 0] = cue
    chunk = torch.zeros(batch, window, horizon, ACTION_DIM)
    later = slice(1, None) if every_frame else slice(window - 1, None)
    chunk[:, later] = scale * cue[:, None, None, None]
    if window == 1 and every_frame:
        chunk.zero_()
    return make_windows(task_state, chunk), cue


def query_windows(batch: int, window: int, horizon: int, generator: torch.Generator, *,
                  scale: float = 1.0) -> tuple[TensorDict, torch.Tensor]:
    """``cue_windows`` (the hard task) with one more task-state channel, 1 at the last (decision) frame and 0
    elsewhere: a query marker, so "when to answer" is in the input. task_state [B, T, 2]."""
    windows, cue = cue_windows(batch, window, horizon, generator, scale=scale)
    marker = torch.zeros(batch, window, 1)
    marker[:, -1] = 1.0
    task_state = torch.cat([windows.get(keys.TASK_STATE), marker], dim=-1)  # [B, T, 2]
    return make_windows(task_state, windows.get(keys.ACTION_CHUNK)), cue


def placed_query_windows(cue: torch.Tensor, window: int, shown: torch.Tensor, decision: torch.Tensor,
                         horizon: int) -> TensorDict:
    """Query-marked windows [B, T]: the cue [B] in the task state at frame ``shown`` [B], the marker and the cue's
    chunk at frame ``decision`` [B] (> shown), frames after the decision padded (the window mask False)."""
    batch = cue.shape[0]
    frame = torch.arange(window)[None, :]  # [1, T]
    task_state = torch.zeros(batch, window, 2)
    task_state[..., 0] = torch.where(frame == shown[:, None], cue[:, None], 0.0)  # the cue at its frame
    task_state[..., 1] = (frame == decision[:, None]).float()  # the marker at the decision frame
    chunk = torch.zeros(batch, window, horizon, ACTION_DIM)
    chunk[frame == decision[:, None]] = cue[:, None, None].expand(batch, horizon, ACTION_DIM)
    return make_windows(task_state, chunk, window_mask=frame <= decision[:, None])


def varied_query_windows(batch: int, window: int, horizon: int,
                         generator: torch.Generator) -> tuple[TensorDict, torch.Tensor]:
    """``query_windows`` whose decision frame d is drawn per window from 1 .. T-1: the marker and the cue's chunk
    at d, frames after d padded (the window mask False). So the read at the decision frame meets 0 .. T-2
    distractor writes instead of always T-2."""
    cue = draw_cue(batch, generator)
    decision = torch.randint(1, window, (batch,), generator=generator)  # [B]
    return placed_query_windows(cue, window, torch.zeros_like(decision), decision, horizon), cue


def cue_blind_floor(num_entries: int, samples: int = 400_000) -> float:
    """E‖A - E[A | A^τ, τ]‖² / ((1-τ)²·num_entries) for A = ±1 (all entries), the best a cue-blind v can do.

    With u* = (A - A^τ)/(1 - τ), the best cue-blind velocity is (E[A | A^τ] - A^τ)/(1 - τ); E[A | A^τ]
    follows from the two Gaussians A^τ ~ N(±τ, (1 - τ)²).
    """
    gen = torch.Generator().manual_seed(0)
    tau = flow.sample_flow_time((samples,), generator=gen).double()  # [S]
    cue = torch.randint(0, 2, (samples,), generator=gen).double() * 2 - 1  # [S]
    noise = torch.randn(samples, num_entries, generator=gen, dtype=torch.float64)  # [S, E]
    x = (1 - tau[:, None]) * noise + tau[:, None] * cue[:, None]  # A^τ [S, E]
    var = (1 - tau).pow(2).clamp(min=1e-12)  # [S]
    posterior_mean = torch.tanh(tau * x.sum(-1) / var)  # E[cue | A^τ] [S]
    return float(((cue - posterior_mean).pow(2) / var).mean())
