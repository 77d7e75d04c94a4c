"""A ManiSkill env that runs a whole action chunk in one TorchRL step (``EnvConfig.chunk_execution="env"``).

The default stack (``chunk_execution="transform"``) runs a chunk through TorchRL's :class:`MultiAction`
(:class:`~recast_rl.envs.transforms.ChunkedActions` + :class:`~recast_rl.envs.transforms.ChunkStepCounter`):
one ``EnvBase.step``, ``step_mdp`` and done check per *env* step: the stack costs 0.7-0.8 ms per env
step on this CPU with the simulator stubbed out (docs/envs.md). :class:`ChunkedManiSkillEnv` runs the H
ManiSkill steps in its own ``_step`` and pays that machinery once per *policy call* (0.12-0.13 ms per env
step). It gives what the transform stack gives, entry for entry (``tests/envs/test_chunk_parity.py``):

- the chunk ``[H, d_a]`` is checked whole before its first step (the same
  :func:`~recast_rl.envs.checks.check_action_chunk` errors), then detached;
- it stops at the first step that terminates or truncates; ``step_count`` counts env steps since the
  reset (the simulator's own ``elapsed_steps``) and truncates at ``max_episode_steps``;
- ``reward`` is the sum over the steps taken (MultiAction's ``reward_aggregation="sum"``);
- the observation is the last step's, and cameras render once per call, at that step.

One env per simulator only (``num_envs == 1``, batch ``()``): a batch-locked GPU simulator has to keep
stepping its other envs after one finishes, which MultiAction's ``"_step"`` mask and the base
env's state restore do (``chunk_execution="transform"``).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded

from recast_rl import keys
from recast_rl.core.validation import is_positive_int, require
from recast_rl.envs.checks import check_action_chunk
from recast_rl.envs.maniskill import ManiSkillEnv


class ChunkedManiSkillEnv(ManiSkillEnv):
    """:class:`~recast_rl.envs.maniskill.ManiSkillEnv` whose step is one policy call of ``chunk_size`` actions.

    Args:
        task_id: a registered ManiSkill env id.
        chunk_size: H, the actions of one step (action spec ``[H, d_a]``).
        max_episode_steps: the episode limit in env steps (what ``ChunkStepCounter`` truncates at).
        **kwargs: ManiSkillEnv's other arguments; ``num_envs`` must be 1.
    """

    def __init__(self, task_id: str, *, chunk_size: int, max_episode_steps: int, **kwargs: Any) -> None:
        require(is_positive_int(chunk_size), "chunk_size", chunk_size, "an int >= 1 (H actions per call)")
        require(is_positive_int(max_episode_steps), "max_episode_steps", max_episode_steps, "an int >= 1")
        num_envs = kwargs.get("num_envs", 1)
        require(num_envs == 1, "num_envs", num_envs,
                "1 (chunks inside the env run one simulator env; a GPU batch needs chunk_execution='transform')")
        self.chunk_size = chunk_size
        self.max_episode_steps = max_episode_steps
        super().__init__(task_id, **kwargs)
        self._action_dim = self._action_shape[-1]

    def _make_specs(self, obs: Any, info: Any) -> None:
        """ManiSkillEnv's specs with an ``[H, d_a]`` action and ChunkStepCounter's ``step_count``."""
        super()._make_specs(obs, info)
        one = self.action_spec  # [d_a]
        H = self.chunk_size
        self.action_spec = Bounded(low=one.space.low.expand(H, *one.shape), high=one.space.high.expand(H, *one.shape),
                                   shape=(H, *one.shape), dtype=one.dtype, device=self.device)
        self.observation_spec[keys.STEP_COUNT] = Bounded(  # StepCounter's spec
            low=0, high=torch.iinfo(torch.int64).max, shape=(1,), dtype=torch.int64, device=self.device)

    def _step_count(self) -> torch.Tensor:
        """Env steps since the reset, int64 ``[1]`` (the simulator counts them)."""
        return self._sim.elapsed_steps.reshape(1).to(torch.int64)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        out = super()._reset(tensordict, **kwargs)
        return out.set(keys.STEP_COUNT, self._step_count())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        chunk = check_action_chunk(tensordict.get(keys.ACTION, None), (), self.chunk_size, self._action_dim,
                                   key=keys.ACTION)  # [H, d_a], detached, finite
        reward = torch.zeros(1, device=self.device)  # [1], the sum over the steps taken
        for action in chunk:
            obs, step_reward, terminated, truncated, info = self._sim.step(self._clip(action.reshape(1, -1), None))
            reward = reward + step_reward.reshape(1).float()
            count = self._step_count()
            truncated = truncated.reshape(1) | (count >= self.max_episode_steps)
            terminated = terminated.reshape(1)
            if bool(terminated | truncated):
                break
        out = self._observe(obs, info, render=self.use_images)
        out[keys.REWARD] = reward.reshape(1, 1)
        out[keys.DONE] = (terminated | truncated).reshape(1, 1)
        out[keys.TERMINATED] = terminated.reshape(1, 1)
        out[keys.TRUNCATED] = truncated.reshape(1, 1)
        out[keys.STEP_COUNT] = count.reshape(1, 1)
        return self._out(out)
