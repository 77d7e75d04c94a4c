"""SO101Env on the simulated SO-101 (helper-9's SO101SimBackend, real ManiSkill/SAPIEN): specs,
LeRobot units in the tensordict, a Collector rollout, and the project's chunked deployment stack."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.envs.utils import RandomPolicy, check_env_specs

from recast_rl import keys
from recast_rl.envs.so101.agent import REST_QPOS
from recast_rl.envs.so101.env import CLIPPED_KEY, SO101Env
from recast_rl.envs.transforms import ChunkedActions, ChunkStepCounter
from recast_rl.policy import RecastPolicy

H = 4  # env steps per policy call in the chunked test
# Without cameras a scene builds in ~1 s; the first wrist-camera render of a scene costs ~15-20 s on
# lavapipe (measured on the 2-core CI box), so the camera tests run in the slow stage.
NO_CAMERAS = dict(cameras=())


@pytest.mark.slow
def test_default_sim_env_with_its_wrist_camera_passes_check_env_specs():
    with SO101Env() as env:
        check_env_specs(env)
        td = env.reset()
        assert td[keys.camera_key("wrist")].shape == (3, 64, 64) and td[keys.camera_key("wrist")].dtype == torch.uint8
        assert td[keys.camera_key("wrist")].float().std() > 0  # a rendered scene, not a blank frame


def test_sim_env_passes_check_env_specs_in_lerobot_units():
    with SO101Env(**NO_CAMERAS) as env:
        check_env_specs(env)
        env.set_seed(0)
        td = env.reset()
        assert keys.IMAGES not in td
        assert td[keys.TASK_STATE].shape == env.observation_spec[keys.TASK_STATE].shape
        assert isinstance(td[keys.INSTRUCTION], str) and td[keys.INSTRUCTION]
        # the rest pose, in degrees (noise 0.02 rad ~ 1 deg); the jaw's URDF range -0.174533..1.74533 rad -> 0-100
        np.testing.assert_allclose(td[keys.PROPRIO][:5].numpy(), np.rad2deg(REST_QPOS[:5]), atol=4.0)
        gripper = 100 * (REST_QPOS[5] + 0.174533) / (1.74533 + 0.174533)
        assert td[keys.PROPRIO][5].item() == pytest.approx(gripper, abs=4.0)


def test_collector_with_a_random_policy_moves_within_max_relative_target():
    env = SO101Env(max_relative_target=5.0, **NO_CAMERAS)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=6, total_frames=12)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2 and batches[0][keys.ACTION].shape == (6, 6)
    for batch in batches:
        proprio, nxt = batch[keys.PROPRIO], batch["next", keys.PROPRIO]  # [6, 6]
        # random targets over the whole range are almost always further than 5 units away
        assert batch["next", CLIPPED_KEY].float().mean() > 0.8
        assert (nxt - proprio).abs().max() <= 5.0 + 0.5  # the PD controller tracks, never overshoots the cap


@pytest.mark.parametrize("cameras", [(), pytest.param(("wrist",), marks=pytest.mark.slow)])
def test_chunked_stack_with_a_tiny_policy_in_a_collector(cameras):
    base = SO101Env(max_relative_target=10.0, cameras=cameras)
    env = TransformedEnv(base, Compose(ChunkStepCounter(max_steps=8), ChunkedActions(max_episode_steps=8)))
    policy = RecastPolicy.from_env(env, "tiny", chunk_size=H)
    env.append_transform(InitTracker())
    env.append_transform(policy.make_tensordict_primer())
    collector = Collector(env, policy, frames_per_batch=3, total_frames=3)
    try:
        (batch,) = list(collector)
    finally:
        collector.shutdown()
    assert batch[keys.ACTION].shape == (3, H, 6)
    assert policy.encoder.cameras == cameras
    assert batch["next", keys.STEP_COUNT].squeeze(-1).tolist() == [4, 8, 4]  # episodes of 8 env steps
    assert batch[keys.IS_INIT].squeeze(-1).tolist() == [True, False, True]
    state = batch["next", keys.FAST_STATE]
    assert all(torch.isfinite(v).all() for v in state.values(True, True))
    assert base.is_closed  # the Collector closed it: the sim backend is disconnected
    assert not base.backend.is_connected
