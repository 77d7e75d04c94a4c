"""make_env's transform order (primer outside the chunk), Collector rollouts, video, ParallelEnv; the
rollouts with the chunk run by the transforms and inside the env (``chunk_execution``)."""

from __future__ import annotations

import imageio.v2 as imageio
import pytest
import torch
from torchrl.collectors import Collector

from recast_rl import keys
from recast_rl.envs.config import EnvConfig, load_env_config
from recast_rl.envs.factory import make_env
from recast_rl.envs.transforms import ChunkedActions
from recast_rl.envs.video import write_rollout_mp4
from tests.support.chunk_policies import CALLS, CountingChunkPolicy

H = 4


@pytest.fixture(scope="module")
def policy():
    return CountingChunkPolicy(chunk_size=H, action_dim=4)


@pytest.fixture(scope="module", params=["transform", "env"])
def chunk_execution(request):
    return request.param


@pytest.fixture(scope="module")
def env(policy, chunk_execution):
    env = make_env(EnvConfig(task_id="PushCube-v1", obs_mode="rgb", chunk_size=H, max_episode_steps=10,
                             chunk_execution=chunk_execution), policy)
    yield env
    env.close()


def test_fast_state_advances_once_per_policy_call(env, policy):
    env.set_seed(0)
    rollout = env.rollout(6, policy, break_when_any_done=False)  # 6 policy calls; episodes of 10 env steps
    steps = rollout["next", keys.STEP_COUNT].squeeze(-1).tolist()
    calls = rollout["next", CALLS].squeeze(-1).tolist()
    # H=4, limit 10: calls of 4, 4, 2 (truncated mid-chunk) env steps, then a new episode
    assert steps == [4, 8, 10, 4, 8, 10]
    assert calls == [1, 2, 3, 1, 2, 3]  # one advance per call, reset on is_init, never lost by step_mdp
    assert rollout[keys.IS_INIT].squeeze(-1).tolist() == [True, False, False, True, False, False]


def test_collector_rollout(policy, chunk_execution):
    # its own env: a Collector closes its env when it has collected total_frames
    env = make_env(EnvConfig(task_id="PushCube-v1", obs_mode="rgb", chunk_size=H, max_episode_steps=10,
                             chunk_execution=chunk_execution), policy)
    collector = Collector(env, policy, frames_per_batch=4, total_frames=8)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    batch = batches[0]
    assert batch[keys.ACTION].shape == (4, H, 4)
    assert batch["next", keys.camera_key("base_camera")].shape == (4, 3, 64, 64)
    assert batch["next", CALLS].squeeze(-1).tolist() == [1, 2, 3, 1]
    assert batch["next", keys.STEP_COUNT].squeeze(-1).tolist() == [4, 8, 10, 4]


def test_rollout_writes_readable_mp4(env, policy, tmp_path):
    rollout = env.rollout(3, policy, break_when_any_done=False)
    path = write_rollout_mp4(rollout, "base_camera", tmp_path / "rollout.mp4", fps=5)
    frames = imageio.mimread(path)
    assert len(frames) == 4 and frames[0].shape == (64, 64, 3)


@pytest.mark.slow  # ~40 s on 2 cores: each worker imports torch + ManiSkill
@pytest.mark.parametrize("execution", ["transform", "env"])
def test_parallel_env_two_workers_partial_reset(policy, execution):
    env = make_env(EnvConfig(task_id="PushCube-v1", chunk_size=H, max_episode_steps=100, chunk_execution=execution),
                   policy, num_workers=2)
    try:
        assert env.batch_size == (2,)
        td = env.reset()
        td = policy(td)
        td = env.step(td)
        nxt = td["next"]
        assert nxt[keys.STEP_COUNT].squeeze(-1).tolist() == [H, H]
        reset_td = nxt.clone().set(keys.RESET_MASK, torch.tensor([[True], [False]]))
        after = env.reset(reset_td)
        assert after[keys.STEP_COUNT].squeeze(-1).tolist() == [0, H]
        assert after[keys.IS_INIT].squeeze(-1).tolist() == [True, False]
    finally:
        env.close()


def test_make_env_refuses_a_policy_with_another_chunk_size():
    from recast_rl.policy import RecastPolicy

    cfg = load_env_config("PushCube", {"obs_mode": "state"})
    policy = RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=12)  # H=4 against the config's 8
    with pytest.raises(ValueError, match=r"policy chunk_size=4 differs from the env config's chunk_size=8"):
        make_env(cfg, policy)


def test_the_four_env_stacks_come_from_one_builder(tmp_path):
    """Training default, evaluation, collection and the SO-101 rollout: the same ``make_env`` layers in the
    same order, one summed reward per policy call wherever actions are chunked (ParallelEnv's buffers need it)."""
    from recast_rl.collection.demos import make_collection_env
    from recast_rl.evaluation.rollout import make_eval_env
    from recast_rl.policy import RecastPolicy
    from tests.support.so101 import STATE_ONLY, rollout_config, rollout_recipe, save_tiny_checkpoint

    def layers(env):
        return [type(t).__name__ for t in env.transform]

    cfg = EnvConfig(task_id="PushCube-v1", chunk_size=H, max_episode_steps=10, pad_to={"task_state": 32})
    policy = RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=12, task_state_dim=32)  # H=4
    checkpoint = save_tiny_checkpoint(tmp_path / "ckpt", STATE_ONLY)
    recipe = rollout_recipe()
    from recast_rl.checkpoint import load_policy

    envs = {
        "default": make_env(cfg),
        "evaluation": make_eval_env(cfg, policy, seed=3),
        "collection": make_collection_env(cfg),
        "so101_rollout": recipe.make_rollout_env(rollout_config(tmp_path, checkpoint, STATE_ONLY),
                                                 load_policy(checkpoint)),
    }
    try:
        assert {name: layers(env) for name, env in envs.items()} == {
            "default": ["PadFeatures", "ChunkStepCounter", "ChunkedActions", "InitTracker"],
            "evaluation": ["PadFeatures", "ChunkStepCounter", "ChunkedActions", "EpisodeSeeds", "InitTracker",
                           "TensorDictPrimer"],
            "collection": ["PadFeatures", "ChunkStepCounter", "InitTracker"],  # one action per env step
            "so101_rollout": ["ChunkStepCounter", "ChunkedActions", "InitTracker", "TensorDictPrimer"],
        }
        for name, env in envs.items():
            chunked = [t for t in env.transform if isinstance(t, ChunkedActions)]
            if name == "collection":
                assert not chunked and env.action_spec.shape == (4,)
                continue
            (chunk,) = chunked
            assert chunk.reward_aggregation == "sum" and chunk.chunk_size == 4, name
            td = env.rand_step(env.reset())  # one policy call of H random actions
            assert td.get(("next", keys.REWARD)).shape == (1,), name  # one reward per call, not [H, 1]
        assert envs["evaluation"].transform[3].first == 3  # the seeding hook of the evaluation
    finally:
        for env in envs.values():
            env.close()


def test_the_chunk_inside_the_env_keeps_the_stacks_layers_around_it():
    """chunk_execution="env": ChunkedManiSkillEnv takes the place of ManiSkillEnv + ChunkStepCounter +
    ChunkedActions in the default and evaluation stacks, the layers around it in the same order; collection
    still steps one action at a time."""
    from recast_rl.collection.demos import make_collection_env
    from recast_rl.envs.chunked_maniskill import ChunkedManiSkillEnv
    from recast_rl.envs.maniskill import ManiSkillEnv
    from recast_rl.evaluation.rollout import make_eval_env
    from recast_rl.policy import RecastPolicy

    cfg = EnvConfig(task_id="PushCube-v1", chunk_size=H, max_episode_steps=10, pad_to={"task_state": 32},
                    chunk_execution="env")
    policy = RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=12, task_state_dim=32)  # H=4
    envs = {"default": make_env(cfg), "evaluation": make_eval_env(cfg, policy, seed=3),
            "collection": make_collection_env(cfg)}
    try:
        assert {name: [type(t).__name__ for t in env.transform] for name, env in envs.items()} == {
            "default": ["PadFeatures", "InitTracker"],
            "evaluation": ["PadFeatures", "EpisodeSeeds", "InitTracker", "TensorDictPrimer"],
            "collection": ["PadFeatures", "ChunkStepCounter", "InitTracker"],
        }
        assert isinstance(envs["default"].base_env, ChunkedManiSkillEnv)
        assert isinstance(envs["evaluation"].base_env, ChunkedManiSkillEnv)
        assert type(envs["collection"].base_env) is ManiSkillEnv and envs["collection"].action_spec.shape == (4,)
        td = envs["evaluation"].rand_step(envs["evaluation"].reset())  # one policy call of H random actions
        assert envs["evaluation"].action_spec.shape == (H, 4)
        assert int(td.get(("next", keys.STEP_COUNT))) == H and td.get(("next", keys.REWARD)).shape == (1,)
        assert envs["evaluation"].transform[1].first == 3  # the seeding hook of the evaluation
    finally:
        for env in envs.values():
            env.close()
