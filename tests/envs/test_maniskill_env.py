"""ManiSkillEnv behaviour: specs of every shipped config, resets, chunks, seeding, rendering."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from recast_rl import keys
from recast_rl.envs.config import ENVS_DIR, SO101_SIM, EnvConfig, load_env_config
from recast_rl.envs.factory import make_base_env, make_env
from recast_rl.envs.maniskill import ManiSkillEnv
from recast_rl.envs.so101.env import SO101Env
from tests.support.chunk_policies import count_renders, succeed_from_step

ALL_CONFIGS = sorted(p.stem for p in Path(ENVS_DIR).glob("*.yaml"))


def _check_config(name: str, overrides: dict) -> None:
    """The config's full stack passes check_env_specs and gives what its obs_mode promises (either base env)."""
    cfg = load_env_config(name, overrides)
    env = make_env(cfg)
    try:
        check_env_specs(env)
        td = env.reset()
        base = env.base_env
        text = td[keys.INSTRUCTION]
        assert isinstance(text, str)
        if isinstance(base, ManiSkillEnv):
            assert cfg.backend != SO101_SIM
            if base.hooks.instruction is None:  # drawn from the config; tasks may write their own
                assert text in base.instructions
        else:  # backend so101_sim: SO101Env in LeRobot units, the task writes the instruction
            assert isinstance(base, SO101Env) and cfg.backend == SO101_SIM
            assert text.startswith("press ")
            assert td.get(keys.PROPRIO).shape == env.action_spec.shape[-1:] == (6,)
        assert td.get(keys.PROPRIO).dtype == torch.float32
        assert (keys.IMAGES in td) == (cfg.obs_mode != "state")
        assert (keys.TASK_STATE in td) == (cfg.obs_mode != "rgb")
    finally:
        env.close()


@pytest.mark.parametrize("name", ALL_CONFIGS)
def test_check_env_specs_every_config_state_obs(name):
    _check_config(name, {"obs_mode": "state"})


def test_check_env_specs_shipped_camera_config():
    _check_config("PickCube", {})  # rgb+state as shipped


@pytest.mark.slow  # every config with its shipped obs mode (cameras): ~5-15 s each on 2 cores
@pytest.mark.parametrize("name", ALL_CONFIGS)
def test_check_env_specs_every_config_as_shipped(name):
    _check_config(name, {})


@pytest.fixture(scope="module")
def state_env():
    env = make_base_env(EnvConfig(task_id="PickCube-v1", obs_mode="state"))
    yield env
    env.close()


@pytest.fixture(scope="module")
def rgb_env():
    env = make_env(EnvConfig(task_id="PickCube-v1", obs_mode="rgb", chunk_size=8, max_episode_steps=100))
    yield env
    env.close()


def test_obs_keys_per_mode(state_env, rgb_env):
    td = state_env.reset()
    assert keys.IMAGES not in td and td.get(keys.TASK_STATE).ndim == 1
    assert set(td.get(keys.EVAL_INFO).keys()) == {"is_grasped", "is_obj_placed", "is_robot_static"}
    td = rgb_env.reset()
    img = td.get(keys.camera_key("base_camera"))
    assert img.dtype == torch.uint8 and img.shape == (3, 64, 64) and img.float().std() > 0
    assert keys.TASK_STATE not in td


def test_partial_reset_respects_reset_mask(state_env):
    state_env.set_seed(1)
    td = state_env.reset()
    action = torch.zeros(4)
    action[2] = 1.0  # move the tcp up
    for _ in range(5):
        td = state_env.step(td.set(keys.ACTION, action))["next"]
    moved = td.get(keys.PROPRIO).clone()
    kept = state_env.reset(td.clone().set(keys.RESET_MASK, torch.tensor([False])))
    assert torch.equal(kept.get(keys.PROPRIO), moved)
    assert state_env._sim.elapsed_steps.item() == 5  # the simulator was not reset
    fresh = state_env.reset(td.clone().set(keys.RESET_MASK, torch.tensor([True])))
    assert not torch.allclose(fresh.get(keys.PROPRIO), moved)
    assert state_env._sim.elapsed_steps.item() == 0


def test_seeding_is_reproducible(state_env):
    def episode(seed):
        state_env.set_seed(seed)
        td = state_env.reset()
        first = td.get(keys.TASK_STATE).clone()
        actions = torch.linspace(-1, 1, 4 * 6).reshape(6, 4)
        for a in actions:
            td = state_env.step(td.set(keys.ACTION, a))["next"]
        second = state_env.reset().get(keys.TASK_STATE)  # unseeded reset: drawn from the seed too
        return first, td.get(keys.TASK_STATE).clone(), second

    a, b = episode(7), episode(7)
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)
    assert not torch.equal(episode(8)[0], a[0])


def _count_renders(env):
    return count_renders(env.base_env)


def test_chunk_renders_once_per_policy_call(rgb_env):
    H = 8
    calls, restore = _count_renders(rgb_env)
    try:
        td = rgb_env.reset()
        assert len(calls) == 1
        td = rgb_env.rand_action(td)
        td.set(keys.ACTION, torch.zeros(H, 4))
        for _ in range(3):
            td = rgb_env.step(td)
            before = td.get(keys.camera_key("base_camera"))
            td = td["next"].set(keys.ACTION, torch.zeros(H, 4))
        assert td.get(keys.STEP_COUNT).item() == 3 * H
        assert len(calls) == 1 + 3  # reset + one per chunk, not one per env step
        assert keys.RENDER_MASK not in td
        assert before.shape == (3, 64, 64)
    finally:
        restore()


def test_truncation_mid_chunk_stops_the_chunk():
    env = make_env(EnvConfig(task_id="PushCube-v1", chunk_size=8, max_episode_steps=5))
    try:
        td = env.reset().set(keys.ACTION, torch.zeros(8, 4))
        out = env.step(td)["next"]
        assert out.get(keys.STEP_COUNT).item() == 5
        assert out.get(keys.TRUNCATED).item() and out.get(keys.DONE).item()
        assert env.base_env._sim.elapsed_steps.item() == 5  # steps 6..8 were never simulated
    finally:
        env.close()


def test_success_mid_chunk_stops_the_chunk_and_renders_terminal_frame(monkeypatch):
    env = make_env(EnvConfig(task_id="PickCube-v1", obs_mode="rgb", chunk_size=8, max_episode_steps=100))
    sim = env.base_env._sim
    succeed_from_step(monkeypatch, sim, 3)  # success fires at env step 3 of the chunk
    calls, restore = _count_renders(env)
    try:
        td = env.reset().set(keys.ACTION, torch.zeros(8, 4))
        out = env.step(td)["next"]
        assert out.get(keys.STEP_COUNT).item() == 3
        assert out.get(keys.TERMINATED).item() and out.get(keys.SUCCESS).item()
        assert sim.elapsed_steps.item() == 3
        assert len(calls) == 2  # reset + the terminal frame
    finally:
        restore()
        env.close()


def test_truncation_mid_chunk_renders_the_final_frame():
    """The limit falls inside a chunk (10 = 8 + 2): the last observation is that step's frame."""
    env = make_env(EnvConfig(task_id="PushCube-v1", obs_mode="rgb", chunk_size=8, max_episode_steps=10))
    calls, restore = _count_renders(env)
    try:
        sweep = torch.zeros(8, 4)
        sweep[:, 2] = 1.0  # move the arm up every step, so every frame differs
        td = env.reset().set(keys.ACTION, sweep)
        td = env.step(td)["next"].set(keys.ACTION, sweep)
        out = env.step(td)["next"]
        assert out.get(keys.STEP_COUNT).item() == 10 and out.get(keys.TRUNCATED).item()
        assert len(calls) == 1 + 2  # reset, end of chunk 1, the truncated step 10
        now = env.base_env.render_frames()["base_camera"]  # the sim is still at step 10
        assert torch.equal(out.get(keys.camera_key("base_camera")), now)
        assert not torch.equal(td.get(keys.camera_key("base_camera")), now)  # step 8's frame differs
    finally:
        restore()
        env.close()
