"""The ``num_envs > 1`` (GPU simulator) code path of ManiSkillEnv, on a fake batched simulator.

ManiSkill's GPU simulator cannot run on the CPU dev machines, so a small stand-in with the same API
(``reset(options={"env_idx"})``, ``step`` on all envs, ``get_state_dict``/``set_state_dict``) drives
the batched logic: partial resets and masked steps inside a chunk.
"""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import pytest
import torch
from torchrl.envs import Compose, StepCounter, TransformedEnv

from recast_rl import keys
from recast_rl.envs import maniskill
from recast_rl.envs.maniskill import ManiSkillEnv
from recast_rl.envs.transforms import ChunkedActions, ChunkStepCounter

N = 3


class _FakeAgent:
    uid = "fake"

    def __init__(self, sim: _FakeSim) -> None:
        self.sim = sim

    @property
    def tcp_pose(self) -> SimpleNamespace:
        return SimpleNamespace(p=torch.cat([self.sim.qpos, self.sim.qpos[:, :1]], -1))  # [N, 3]


class _FakeSim:
    """N point robots; x += action; success when x >= 1 (terminates, as ManiSkill does)."""

    def __init__(self, num_envs: int) -> None:
        self.num_envs, self.device = num_envs, torch.device("cpu")
        self.qpos = torch.zeros(num_envs, 2)  # [N, 2]
        self.elapsed = torch.zeros(num_envs, dtype=torch.int64)
        self.agent = _FakeAgent(self)
        self.scene = SimpleNamespace(sensors={})
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,))
        self._hidden_objects = []

    def get_info(self) -> dict:
        success = self.qpos[:, 0] >= 1.0
        return {
            "success": success,
            "is_moved": self.qpos.abs().sum(-1) > 0,
            "moves": self.elapsed.to(torch.int32),  # an integer evaluate() entry: published as int64
            "elapsed_steps": self.elapsed.clone(),  # ManiSkill's own counter: not an eval entry
        }

    def get_obs(self, info=None, unflattened=False) -> dict:
        return {"agent": {"qpos": self.qpos.clone()}, "extra": {"x": self.qpos[:, :1].clone()}}

    def reset(self, seed=None, options=None):
        idx = (options or {}).get("env_idx", torch.arange(self.num_envs))
        self.qpos[idx] = 0.0
        self.elapsed[idx] = 0
        info = self.get_info()
        return self.get_obs(info), info

    def step(self, action):
        self.qpos += action
        self.elapsed += 1
        info = self.get_info()
        return self.get_obs(info), info["success"].float(), info["success"].clone(), torch.zeros(N, dtype=bool), info

    def get_state_dict(self) -> dict:
        return {"qpos": self.qpos.clone(), "elapsed": self.elapsed.clone()}

    def set_state_dict(self, state, env_idx) -> None:
        self.qpos[env_idx] = state["qpos"]
        self.elapsed[env_idx] = state["elapsed"]


class _FakeTask:
    def __init__(self, *args, robot_uids="fake", **kwargs) -> None: ...


@pytest.fixture
def batched_env(monkeypatch):
    sim = _FakeSim(N)
    monkeypatch.setitem(maniskill.REGISTERED_ENVS, "FakeBatched-v1", SimpleNamespace(cls=_FakeTask))
    monkeypatch.setattr(
        maniskill.gym, "make", lambda task_id, **kwargs: SimpleNamespace(unwrapped=sim, close=lambda: None)
    )
    env = ManiSkillEnv("FakeBatched-v1", obs_mode="state", num_envs=N, sim_backend="physx_cuda", robot="fake")
    return env, sim


def test_specs_are_batched(batched_env):
    env, _ = batched_env
    assert env.batch_size == (N,)
    td = env.reset()
    assert td.get(keys.PROPRIO).shape == (N, 5) and td.get(keys.TASK_STATE).shape == (N, 1)
    assert td.get(keys.eval_info_key("is_moved")).shape == (N, 1)
    assert env.eval_integers == ("moves",)
    moves = td.get(keys.eval_info_key("moves"))
    assert moves.dtype == torch.int64 and moves.shape == (N, 1)
    assert env.observation_spec[keys.eval_info_key("moves")].dtype == torch.int64
    assert keys.eval_info_key("elapsed_steps") not in env.observation_spec.keys(True)
    assert td[keys.INSTRUCTION] == [""] * N


def test_partial_reset_resets_only_the_masked_envs(batched_env):
    env, sim = batched_env
    td = env.reset()
    td = env.step(td.set(keys.ACTION, torch.full((N, 2), 0.4)))["next"]
    out = env.reset(td.clone().set(keys.RESET_MASK, torch.tensor([[False], [True], [False]])))
    assert out.get(keys.PROPRIO)[:, 0].tolist() == pytest.approx([0.4, 0.0, 0.4])
    assert sim.elapsed.tolist() == [1, 0, 1]


def test_done_mid_chunk_freezes_that_env_while_others_finish(batched_env):
    env, sim = batched_env
    H = 4
    chunked = TransformedEnv(env, Compose(ChunkStepCounter(max_steps=100), ChunkedActions()))
    td = chunked.reset()
    chunk = torch.full((N, H, 2), 0.1)
    chunk[0] = 0.5  # env 0 reaches x >= 1 at step 2 of the chunk
    out = chunked.step(td.set(keys.ACTION, chunk))["next"]
    assert out.get(keys.DONE).squeeze(-1).tolist() == [True, False, False]
    assert out.get(keys.STEP_COUNT).squeeze(-1).tolist() == [2, 4, 4]  # ChunkStepCounter: masked steps not counted
    # env 0 did not move after its done: its state was restored on the masked steps
    assert sim.qpos[:, 0].tolist() == pytest.approx([1.0, 0.4, 0.4])
    assert sim.elapsed.tolist() == [2, 4, 4]
    assert out.get(keys.PROPRIO)[:, 0].tolist() == pytest.approx([1.0, 0.4, 0.4])
    assert out.get(keys.SUCCESS).squeeze(-1).tolist() == [True, False, False]
    assert out.get(keys.eval_info_key("moves")).squeeze(-1).tolist() == [2, 4, 4]  # env 0's value at its done


def _one_chunk(env, counter: StepCounter, env0: float, others: float):
    """One chunk of 4 steps through ``counter`` + ChunkedActions: env 0 acts ``env0``, the others ``others``."""
    chunked = TransformedEnv(env, Compose(counter, ChunkedActions()))
    td = chunked.reset()
    chunk = torch.full((N, 4, 2), others)
    chunk[0] = env0
    return chunked.step(td.set(keys.ACTION, chunk))["next"]


def test_torchrl_step_counter_counts_masked_steps(batched_env):
    """Why ChunkStepCounter exists: torchrl's StepCounter adds the steps an env was masked out of."""
    env, _ = batched_env
    out = _one_chunk(env, StepCounter(max_steps=100), 0.5, 0.1)
    assert out.get(keys.STEP_COUNT).squeeze(-1).tolist() == [4, 4, 4]


def test_truncation_of_one_env_survives_masked_steps(batched_env):
    env, _ = batched_env
    out = _one_chunk(env, ChunkStepCounter(max_steps=3), 0.5, 0.0)  # env 0 succeeds at step 2; 1 and 2 truncate at 3
    assert out.get(keys.STEP_COUNT).squeeze(-1).tolist() == [2, 3, 3]
    assert out.get(keys.DONE).squeeze(-1).tolist() == [True, True, True]
    assert out.get(keys.TRUNCATED).squeeze(-1).tolist() == [False, True, True]
    assert out.get(keys.TERMINATED).squeeze(-1).tolist() == [True, False, False]


def test_masked_steps_earn_no_reward(batched_env):
    """Env 0 succeeds (reward 1) at step 2; the two steps it is masked out of add nothing."""
    env, _ = batched_env
    rewards = _one_chunk(env, ChunkStepCounter(max_steps=100), 0.5, 0.1).get(keys.REWARD)  # [N, 4, 1] stacked
    assert rewards[0].squeeze(-1).tolist() == [0.0, 1.0, 0.0, 0.0]
    assert rewards[1:].abs().sum() == 0
