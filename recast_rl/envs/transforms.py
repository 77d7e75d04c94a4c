"""Transforms of the env stack: chunked actions that render only the chunk's last frame, and a
step counter that does not count the steps a batched env skipped inside a chunk."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import MultiAction, StepCounter, Transform

from recast_rl import keys
from recast_rl.core.validation import is_positive_int, require
from recast_rl.envs.checks import check_action_chunk


class ChunkedActions(MultiAction):
    """:class:`MultiAction` (one policy call runs H env steps, stopping at a mid-chunk done) that
    also tells the base env which steps' camera frames are consumed.

    With ``stack_observations=False`` only the chunk's last observation survives, so every step
    but the last carries ``"_render" = False`` and :class:`~recast_rl.envs.maniskill.ManiSkillEnv`
    skips rendering there (done steps still render). At H=8 and a 64x64 camera this makes a policy
    call several times cheaper on CPU (``benchmarks/env_throughput.py``).

    With ``chunk_size=H`` the action spec is ``[*B, H, d_a]`` and every chunk is checked whole before
    its first step (:func:`~recast_rl.envs.checks.check_action_chunk`): another length, another
    width or shape, or a non-finite entry is a ValueError with nothing stepped. Without it (``None``)
    any length runs, as in torchrl's MultiAction (spec ``[*B, -1, d_a]``). The chunk is detached
    before it reaches the base env: actions are data.
    """

    def __init__(self, *, max_episode_steps: int | None = None, chunk_size: int | None = None, **kwargs) -> None:
        """``max_episode_steps``: the step limit of the ``StepCounter`` inside the chunk. The step it
        truncates is rendered too (the base env cannot see that limit), so the last observation of
        a truncated episode is never a frame left over from an earlier step. ``chunk_size``: H, the
        exact number of actions per policy call (``None``: any)."""
        if kwargs.get("stack_observations", False):
            raise ValueError(
                "stack_observations=True keeps every step's observation, so every frame would have "
                "to be rendered; use torchrl's MultiAction for that"
            )
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps <= 0):
            raise ValueError(f"max_episode_steps={max_episode_steps!r}; expected a positive int or None")
        if kwargs.get("dim", 1) != 1:
            raise ValueError(f"dim={kwargs['dim']!r} is invalid: expected 1 (chunks are [*batch, H, d_a])")
        if chunk_size is not None:
            require(is_positive_int(chunk_size), "chunk_size", chunk_size, "an int >= 1 (H actions per call) or None")
        super().__init__(stack_observations=False, **kwargs)
        self.max_episode_steps = max_episode_steps
        self.chunk_size = chunk_size

    def _write_chunk_action(self, td, index, global_idx, active, *, actions):
        if global_idx is None:
            # MultiAction's replace() makes a shallow copy of ``td`` first; ``td`` is this call's own (the
            # inverse pass's copy, then each step_mdp's result), so writing into it is the same and cheaper
            td.update(actions[index])
        else:
            td = super()._write_chunk_action(td, index, global_idx, active, actions=actions)
        render = self._render_mask(td, last=index == len(actions) - 1)
        if render is None:
            td.pop(keys.RENDER_MASK, None)  # absent: render
        else:
            td.set(keys.RENDER_MASK, render)
        return td

    def _render_mask(self, td: TensorDictBase, *, last: bool) -> torch.Tensor | None:
        """``"_render"`` bool ``[*B]`` of one step: the chunk's last step, and a step that truncates (the
        step count reaches ``max_episode_steps``); ``None`` when every env renders."""
        if last:
            return None
        count = td.get(keys.STEP_COUNT, None)  # [*B, 1], env steps taken before this one
        if self.max_episode_steps is None or count is None:
            return torch.zeros(td.shape, dtype=torch.bool, device=td.device)
        render = (count.reshape(td.shape) + 1) >= self.max_episode_steps  # this step truncates
        return None if render.all() else render

    def _accumulate_rewards(self, next_td, active, global_idx):
        """MultiAction's running reward sum (``reward_aggregation="sum"``) of one step without its
        per-step TensorDict copies: ``total + where(active, reward, 0)`` per reward key, as there.
        The other aggregations, and a batch already split at a done (``global_idx``), go through
        MultiAction's own."""
        if self.reward_aggregation != "sum" or global_idx is not None:
            return super()._accumulate_rewards(next_td, active, global_idx)
        reward_keys = self.parent.reward_keys
        if self._reward_total is None:
            self._reward_total = next_td.select(*reward_keys).new_zeros(self._reward_batch_size)
        for key in reward_keys:
            reward = next_td.get(key)
            live = active.to(reward.device)
            live = live.reshape(*live.shape, *([1] * (reward.ndim - live.ndim)))
            self._reward_total.set(key, self._reward_total.get(key) + torch.where(live, reward, 0))

    def _check_chunks(self, tensordict: TensorDictBase) -> None:
        """Check every chunk of ``tensordict`` (a shallow copy: ``Transform.inv`` clones) before any
        step, and put it back detached."""
        parent = self.parent
        action_keys = self.in_keys_inv or parent.action_keys
        chunk_keys = self.out_keys_inv or action_keys
        for action_key, chunk_key in zip(action_keys, chunk_keys, strict=True):
            chunk = tensordict.get(chunk_key, None)
            if chunk is None:
                continue  # MultiAction names the missing key
            action_dim = parent.full_action_spec[action_key].shape[-1]
            tensordict.set(chunk_key, check_action_chunk(chunk, tensordict.shape, self.chunk_size, action_dim,
                                                         key=chunk_key))

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        preset = tensordict.get("next", None)  # what the policy wrote for next, e.g. ("next", fast_state)
        self._check_chunks(tensordict)
        out = super()._inv_call(tensordict)
        out.pop(keys.RENDER_MASK, None)
        step = out.get(keys.STEP_MASK, None)
        if preset is not None and step is not None and not step.any():
            # Every env finished inside the chunk. TorchRL then builds "next" from the root entries
            # (EnvBase._skip_tensordict) and drops the policy's ("next", state): the state update of
            # this call would be lost. Put it at the root so "next" carries it.
            out.update(preset)
        return out

    def transform_input_spec(self, input_spec: TensorSpec) -> TensorSpec:
        """MultiAction's chunk spec, with the chunk dimension ``H`` instead of ``-1`` when ``chunk_size`` is set."""
        if self.chunk_size is None:
            return super().transform_input_spec(input_spec)
        action_spec = input_spec["full_action_spec"]
        action_keys = self.in_keys_inv or list(action_spec.keys(True, True))
        one_step = {key: action_spec[key].clone() for key in action_keys}  # [*B, d_a] each
        input_spec = super().transform_input_spec(input_spec)
        action_spec = input_spec["full_action_spec"]
        chunk_keys = self.out_keys_inv or action_keys
        ndim = input_spec.ndim
        for action_key, chunk_key in zip(action_keys, chunk_keys, strict=True):
            leaf = one_step[action_key].unsqueeze(ndim)  # [*B, 1, d_a]
            shape = leaf.shape
            action_spec[chunk_key] = leaf.expand((*shape[:ndim], self.chunk_size, *shape[ndim + 1:]))  # [*B, H, d_a]
        input_spec["full_action_spec"] = action_spec
        return input_spec


class CheckActionChunks(Transform):
    """The checks of :class:`ChunkedActions` on a batch of chunks ``[*B, H, d_a]`` that crosses a process
    boundary (``make_env(num_workers=n)``: the outer env of a ParallelEnv, whose workers chunk): a bad
    chunk is a ValueError naming its shape before it is copied into the workers' buffers, and the
    chunk is detached. The action spec is left as it is (the workers' ``[*B, H, d_a]``)."""

    def __init__(self, chunk_size: int) -> None:
        require(is_positive_int(chunk_size), "chunk_size", chunk_size, "an int >= 1 (H actions per call)")
        super().__init__(in_keys_inv=[keys.ACTION], out_keys_inv=[keys.ACTION])
        self.chunk_size = chunk_size

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        chunk = tensordict.get(keys.ACTION, None)
        if chunk is not None:
            action_dim = self.parent.full_action_spec[keys.ACTION].shape[-1]
            tensordict.set(keys.ACTION, check_action_chunk(chunk, tensordict.shape, self.chunk_size, action_dim))
        return tensordict

    def transform_input_spec(self, input_spec: TensorSpec) -> TensorSpec:
        return input_spec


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
