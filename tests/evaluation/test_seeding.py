"""Common random numbers: worker seed schedules, EpisodeSeeds on a real PushCube env, EpisodeNoise as a
pure function of (noise_seed, episode_seed, call), and the policy's use of ``flow_noise``."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, InitTracker, TransformedEnv

from recast_rl import keys
from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import make_worker_env
from recast_rl.envs.transforms import ChunkedActions
from recast_rl.evaluation.seeding import EpisodeNoise, EpisodeSeeds, call_noise_seed, worker_quotas
from recast_rl.policy import RecastPolicy
from tests.support.toy_env import ToyEnv

H, D_A = 4, 3  # chunk size and action dim of the synthetic noise tests



# --- worker quotas ---------------------------------------------------------------------------------
@pytest.mark.parametrize("num_workers", [1, 2, 3, 4])
@pytest.mark.parametrize("episodes", range(1, 10))
def test_worker_quotas_pick_exactly_the_first_seeds(num_workers, episodes):
    quotas = worker_quotas(episodes, num_workers)
    assert len(quotas) == num_workers and sum(quotas) == episodes
    assert max(quotas) - min(quotas) <= 1
    base = 100
    seeds = [base + w + num_workers * j for w in range(num_workers) for j in range(quotas[w])]
    assert sorted(seeds) == list(range(base, base + episodes))  # no seed twice, none missing


@pytest.mark.parametrize(("episodes", "num_workers"), [(0, 1), (3, 0), (-1, 2)])
def test_worker_quotas_refuse_non_positive(episodes, num_workers):
    with pytest.raises(ValueError, match=f"episodes={episodes}, num_workers={num_workers}"):
        worker_quotas(episodes, num_workers)


@pytest.mark.parametrize(("kwargs", "field"), [
    (dict(first=-1), "first=-1"), (dict(first=1.5), "first=1.5"), (dict(first=0, stride=0), "stride=0"),
])
def test_episode_seeds_refuses_bad_schedule(kwargs, field):
    with pytest.raises(ValueError, match=field):
        EpisodeSeeds(**kwargs)


# --- EpisodeSeeds on a real env ----------------------------------------------------------------------
def _seeded_pushcube(first: int, stride: int = 1) -> TransformedEnv:
    env = make_worker_env(load_env_config("PushCube", {"obs_mode": "state"}))
    env.append_transform(EpisodeSeeds(first, stride))
    return env


def test_episode_seeds_schedule_and_scenes_on_pushcube():
    env = _seeded_pushcube(7, stride=3)
    fresh = _seeded_pushcube(10)
    try:
        assert env.observation_spec[keys.EPISODE_SEED].dtype == torch.int64
        first = env.reset()
        assert first.get(keys.EPISODE_SEED).tolist() == [7]
        step = env.step(first.set(keys.ACTION, torch.zeros(8, 4)))
        assert step.get(("next", keys.EPISODE_SEED)).tolist() == [7]  # published on every step too
        second = env.reset()
        assert second.get(keys.EPISODE_SEED).tolist() == [10]
        third = env.reset()
        assert third.get(keys.EPISODE_SEED).tolist() == [13]

        reference = fresh.reset()
        assert reference.get(keys.EPISODE_SEED).tolist() == [10]
        # the scene of the schedule's seed 10 is the scene of a fresh env's seed 10, and not seed 7's
        assert torch.equal(second.get(keys.TASK_STATE), reference.get(keys.TASK_STATE))
        assert torch.equal(second.get(keys.PROPRIO), reference.get(keys.PROPRIO))
        assert not torch.equal(first.get(keys.TASK_STATE), second.get(keys.TASK_STATE))
        assert not torch.equal(third.get(keys.TASK_STATE), second.get(keys.TASK_STATE))
    finally:
        env.close()
        fresh.close()


def test_episode_seeds_refuses_a_step_before_reset():
    seeds = EpisodeSeeds(3)
    with pytest.raises(RuntimeError, match="before the first reset"):
        seeds._step(TensorDict({}, []), TensorDict({}, []))


# --- EpisodeNoise ------------------------------------------------------------------------------------
def _noise(episode_seeds, step_counts, noise_seed=0):
    td = TensorDict({
        keys.EPISODE_SEED: torch.tensor(episode_seeds).reshape(-1, 1),
        keys.STEP_COUNT: torch.tensor(step_counts).reshape(-1, 1),
    }, batch_size=[len(episode_seeds)])
    return EpisodeNoise(noise_seed, H, D_A)(td).get(keys.FLOW_NOISE)


def test_episode_noise_is_a_pure_function_of_seed_episode_and_call():
    noise = _noise([5, 5, 5, 6, 5], [0, 3, 4, 0, 8])  # calls 0, 0, 1, 0, 2
    assert noise.shape == (5, H, D_A) and noise.dtype == torch.float32
    assert torch.equal(noise[0], noise[1])  # step 3 is still call 0 (H = 4)
    assert not torch.equal(noise[0], noise[2])  # another call
    assert not torch.equal(noise[0], noise[3])  # another episode
    assert not torch.equal(noise[2], noise[4])
    again = _noise([6, 5], [0, 4])  # a new module, another batch layout: the same values
    assert torch.equal(again[0], noise[3]) and torch.equal(again[1], noise[2])
    assert not torch.equal(_noise([5], [0], noise_seed=1)[0], noise[0])
    # the values are N(0, 1) draws from the call's own generator seed
    gen = torch.Generator().manual_seed(call_noise_seed(0, 5, 1))
    assert torch.equal(noise[2], torch.randn(H, D_A, generator=gen))


def test_episode_noise_keeps_batch_dims():
    td = TensorDict({keys.EPISODE_SEED: torch.tensor([[[1], [2]]]), keys.STEP_COUNT: torch.tensor([[[0], [8]]])},
                    batch_size=[1, 2])
    out = EpisodeNoise(0, H, D_A)(td).get(keys.FLOW_NOISE)
    assert out.shape == (1, 2, H, D_A)
    assert torch.equal(out[0, 1], _noise([2], [8])[0])


@pytest.mark.parametrize("missing", [keys.EPISODE_SEED, keys.STEP_COUNT])
def test_episode_noise_refuses_missing_entries(missing):
    td = TensorDict({keys.EPISODE_SEED: torch.zeros(2, 1, dtype=torch.int64),
                     keys.STEP_COUNT: torch.zeros(2, 1, dtype=torch.int64)}, batch_size=[2])
    del td[missing]
    with pytest.raises(KeyError, match=missing):
        EpisodeNoise(0, H, D_A)(td)


def test_call_noise_seeds_differ():
    seeds = {call_noise_seed(0, e, c) for e in range(20) for c in range(20)}
    assert len(seeds) == 400 and all(0 <= s < 2**63 for s in seeds)


# --- the policy reads flow_noise ---------------------------------------------------------------------
def _toy_policy_and_obs(num_envs=2):
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", "shared", action_dim=3, proprio_dim=5, task_state_dim=4).eval()
    env = TransformedEnv(ToyEnv((9,) * num_envs), Compose(ChunkedActions(), InitTracker(),
                                                          policy.make_tensordict_primer()))
    return policy, env.reset()


@torch.no_grad()
def test_policy_uses_flow_noise_instead_of_its_generator():
    policy, obs = _toy_policy_and_obs()
    chunk = policy.config.expert.chunk_size
    noise = torch.randn(2, chunk, 3, generator=torch.Generator().manual_seed(11))

    def act(generator_seed, flow_noise=None):
        policy.noise_generator = torch.Generator().manual_seed(generator_seed)
        td = obs.clone()
        if flow_noise is not None:
            td.set(keys.FLOW_NOISE, flow_noise)
        out = policy(td)
        return out.get(keys.ACTION), out.get(keys.NEXT_FAST_STATE)

    action_1, state_1 = act(1, noise)
    action_2, state_2 = act(2, noise)
    assert torch.equal(action_1, action_2)  # the generator is not used
    assert torch.equal(state_1.get("w1"), state_2.get("w1"))
    assert not torch.equal(act(1)[0], act(2)[0])  # without flow_noise the generator matters
    assert not torch.equal(act(1, noise + 1.0)[0], action_1)  # and the noise given is the noise used
    # a generator seeded like the noise reproduces the flow_noise result
    policy.noise_generator = torch.Generator().manual_seed(11)
    assert torch.allclose(policy(obs.clone()).get(keys.ACTION), action_1)


@pytest.mark.parametrize("shape", [(2, 3, 3), (2, 4, 2), (2, 4, 3, 1)])
def test_policy_refuses_flow_noise_of_wrong_shape(shape):
    policy, obs = _toy_policy_and_obs()
    with pytest.raises(ValueError, match=r"flow_noise.*shape \(" + ", ".join(map(str, shape)) + r"\).*\(2, 4, 3\)"):
        policy(obs.set(keys.FLOW_NOISE, torch.zeros(shape)))
