"""A small real TorchRL env for policy tests that do not need a simulator.

A batch of ``len(episode_lens)`` envs; env i ends its episode after ``episode_lens[i]`` steps.
It honours TorchRL's ``"_reset"`` (partial resets) and ``"_step"`` (partial steps, used by
``MultiAction`` to stop a chunk at a mid-chunk done) masks. Observations are deterministic
functions of each env's step count.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from recast_rl import keys


class ToyEnv(EnvBase):
    def __init__(self, episode_lens: tuple[int, ...] = (9,), proprio_dim: int = 5, task_state_dim: int = 4,
                 action_dim: int = 3, instruction: str = "press blue twice") -> None:
        n = len(episode_lens)
        super().__init__(batch_size=torch.Size([n]))
        self.episode_lens = torch.tensor(episode_lens)
        self.instruction = instruction
        self.observation_spec = Composite(
            {keys.PROPRIO: Unbounded(shape=(n, proprio_dim)), keys.TASK_STATE: Unbounded(shape=(n, task_state_dim)),
             keys.INSTRUCTION: NonTensor(shape=(n,), example_data=instruction),
             "t": Unbounded(shape=(n, 1), dtype=torch.int64)}, shape=(n,))
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, action_dim))
        self.reward_spec = Unbounded(shape=(n, 1))
        self._proprio_dim, self._task_state_dim = proprio_dim, task_state_dim
        self._t = torch.zeros(n, dtype=torch.int64)
        self.steps_taken = torch.zeros(n, dtype=torch.int64)  # physics steps per env, for chunk tests

    def _obs(self) -> TensorDict:
        phase = self._t.float()[:, None]  # [n, 1]
        td = TensorDict({
            keys.PROPRIO: torch.sin(phase + torch.arange(self._proprio_dim, dtype=torch.float32)),
            keys.TASK_STATE: torch.cos(phase * torch.arange(1, self._task_state_dim + 1, dtype=torch.float32)),
            "t": self._t[:, None].clone(),
        }, self.batch_size)
        td.set_non_tensor(keys.INSTRUCTION, self.instruction)
        return td

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        mask = torch.ones(self.batch_size, dtype=torch.bool)
        if tensordict is not None and keys.RESET_MASK in tensordict:
            mask = tensordict.get(keys.RESET_MASK).reshape(self.batch_size)
        self._t = torch.where(mask, 0, self._t)
        td = self._obs()
        done = self._t[:, None] >= self.episode_lens[:, None]
        td.set(keys.DONE, done)
        td.set(keys.TERMINATED, done.clone())
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        active = torch.ones(self.batch_size, dtype=torch.bool)
        if keys.STEP_MASK in tensordict:
            active = tensordict.get(keys.STEP_MASK).reshape(self.batch_size)
        self._t = self._t + active.long()
        self.steps_taken += active.long()
        td = self._obs()
        done = self._t[:, None] >= self.episode_lens[:, None]
        td.set(keys.REWARD, torch.zeros(*self.batch_size, 1))
        td.set(keys.DONE, done)
        td.set(keys.TERMINATED, done.clone())
        return td

    def _set_seed(self, seed: int | None) -> None:
        pass


__all__ = ["ToyEnv"]
