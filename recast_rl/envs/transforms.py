"""Transforms of the env stack: chunked actions that render only the chunk's last frame."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import MultiAction

from recast_rl import keys


class ChunkedActions(MultiAction):
    """:class:`MultiAction` (one policy call runs H env steps, stopping at a mid-chunk done) that
    also tells the base env which steps' camera frames are consumed.

    With ``stack_observations=False`` only the chunk's last observation survives, so every step
    but the last carries ``"_render" = False`` and :class:`~recast_rl.envs.maniskill.ManiSkillEnv`
    skips rendering there (done steps still render). At H=8 and a 64x64 camera this makes a policy
    call several times cheaper on CPU (``benchmarks/env_throughput.py``).
    """

    def __init__(self, **kwargs) -> None:
        if kwargs.get("stack_observations", False):
            raise ValueError(
                "stack_observations=True keeps every step's observation, so every frame would have "
                "to be rendered; use torchrl's MultiAction for that"
            )
        super().__init__(stack_observations=False, **kwargs)

    def _write_chunk_action(self, td, index, global_idx, active, *, actions):
        td = super()._write_chunk_action(td, index, global_idx, active, actions=actions)
        if index == len(actions) - 1:
            td.pop(keys.RENDER_MASK, None)  # absent: render
        else:
            td.set(keys.RENDER_MASK, torch.zeros(td.shape, dtype=torch.bool, device=td.device))
        return td

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        preset = tensordict.get("next", None)  # what the policy wrote for next, e.g. ("next", fast_state)
        out = super()._inv_call(tensordict)
        out.pop(keys.RENDER_MASK, None)
        step = out.get(keys.STEP_MASK, None)
        if preset is not None and step is not None and not step.any():
            # Every env finished inside the chunk. TorchRL then builds "next" from the root entries
            # (EnvBase._skip_tensordict) and drops the policy's ("next", state): the state update of
            # this call would be lost. Put it at the root so "next" carries it.
            out.update(preset)
        return out
