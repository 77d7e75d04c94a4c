"""Transforms of the env stack: chunked actions that render only the chunk's last frame, and a
step counter that does not count the steps a batched env skipped inside a chunk."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import MultiAction, StepCounter, Transform

from recast_rl import keys


class ChunkedActions(MultiAction):
    """:class:`MultiAction` (one policy call runs H env steps, stopping at a mid-chunk done) that
    also tells the base env which steps' camera frames are consumed.

    With ``stack_observations=False`` only the chunk's last observation survives, so every step
    but the last carries ``"_render" = False`` and :class:`~recast_rl.envs.maniskill.ManiSkillEnv`
    skips rendering there (done steps still render). At H=8 and a 64x64 camera this makes a policy
    call several times cheaper on CPU (``benchmarks/env_throughput.py``).
    """

    def __init__(self, *, max_episode_steps: int | None = None, **kwargs) -> None:
        """``max_episode_steps``: the step limit of the ``StepCounter`` inside the chunk. The step it
        truncates is rendered too (the base env cannot see that limit), so the last observation of
        a truncated episode is never a frame left over from an earlier step."""
        if kwargs.get("stack_observations", False):
            raise ValueError(
                "stack_observations=True keeps every step's observation, so every frame would have "
                "to be rendered; use torchrl's MultiAction for that"
            )
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps <= 0):
            raise ValueError(f"max_episode_steps={max_episode_steps!r}; expected a positive int or None")
        super().__init__(stack_observations=False, **kwargs)
        self.max_episode_steps = max_episode_steps

    def _write_chunk_action(self, td, index, global_idx, active, *, actions):
        td = super()._write_chunk_action(td, index, global_idx, active, actions=actions)
        render = torch.full(td.shape, index == len(actions) - 1, dtype=torch.bool, device=td.device)
        count = td.get(keys.STEP_COUNT, None)  # [*B, 1], env steps taken before this one
        if self.max_episode_steps is not None and count is not None:
            render |= (count.reshape(td.shape) + 1) >= self.max_episode_steps  # this step truncates
        if render.all():
            td.pop(keys.RENDER_MASK, None)  # absent: render
        else:
            td.set(keys.RENDER_MASK, render)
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


class ChunkStepCounter(StepCounter):
    """:class:`StepCounter` that honours ``"_step"``: an env masked out of a step keeps its count.

    With a batch-locked env (ManiSkill's GPU simulator, ``num_envs > 1``), :class:`MultiAction`
    keeps stepping the batch after one env is done and masks it with ``"_step"``; torchrl's
    StepCounter would still add 1 to its ``step_count`` (an episode of 2 steps inside a chunk of
    4 would report 4). Masked envs keep their count and their done / terminated / truncated.
    """

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        step = tensordict.get(keys.STEP_MASK, None)  # bool [*B] or None
        next_tensordict = super()._step(tensordict, next_tensordict)
        if step is None or step.all():
            return next_tensordict
        keep = ~step.reshape(tensordict.shape)  # [*B]
        held = [*self.step_count_keys, *self.truncated_keys, *self.done_keys, *self.parent.done_keys]
        for key in dict.fromkeys(held):  # in the input: the values the env had before this step
            old = tensordict.get(key, None)
            if old is None:
                continue
            new = next_tensordict.get(key)
            mask = keep.reshape(*keep.shape, *([1] * (new.ndim - keep.ndim)))
            next_tensordict.set(key, torch.where(mask, old, new))
        return next_tensordict


class PadFeatures(Transform):
    """Zero-pad low-dim observations (``proprio``, ``task_state``) ``[*B, d]`` to ``[*B, width]``, the
    values at columns ``offset .. offset + d`` (``EnvConfig.pad_to`` / ``pad_offset``).

    The env side of ``collect_demos pad_to=...``: tasks of one multi-task store share a schema by
    zero-padding, so a policy trained on it needs the same padding in every env. Refuses an
    observation wider than its target (nothing is cut).
    """

    def __init__(self, widths: dict[str, int], offsets: dict[str, int] | None = None) -> None:
        super().__init__(in_keys=list(widths), out_keys=list(widths))
        self.widths = dict(widths)
        self.offsets = {key: int((offsets or {}).get(key, 0)) for key in widths}

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for key, width in self.widths.items():
            value = next_tensordict.get(key, None)
            if value is not None:
                offset = self.offsets[key]
                next_tensordict.set(key, torch.nn.functional.pad(value, (offset, width - offset - value.shape[-1])))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key, width in self.widths.items():
            if key not in observation_spec:
                raise KeyError(f"pad_to names {key!r}, which this env does not observe "
                               f"(observations: {sorted(map(str, observation_spec.keys()))})")
            spec = observation_spec[key]
            if self.offsets[key] + spec.shape[-1] > width:
                raise ValueError(f"pad_to[{key!r}]={width} with offset {self.offsets[key]} but the env's {key} has "
                                 f"width {spec.shape[-1]}: padding never cuts an observation")
            observation_spec[key] = Unbounded(shape=(*spec.shape[:-1], width), dtype=spec.dtype, device=spec.device)
        return observation_spec
