"""A camera env holds SAPIEN's render context for the process; a later camera env renders the same frames."""

import pytest
import torch

from recast_rl import keys
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.factory import make_env
from recast_rl.envs.render_context import held_render_devices, hold_render_context, release_render_contexts

CAMERA = EnvConfig(task_id="PickCube-v1", obs_mode="rgb", chunk_size=4, max_episode_steps=50)


def _first_frame(cfg: EnvConfig) -> torch.Tensor:
    """The base camera's picture [3, H, W] after a seeded reset of a fresh env (closed afterwards)."""
    env = make_env(cfg)
    try:
        env.set_seed(7)
        return env.reset().get(keys.camera_key("base_camera")).clone()
    finally:
        env.close()


def test_a_state_env_holds_no_render_context():
    release_render_contexts()
    make_env(EnvConfig(task_id="PickCube-v1", obs_mode="state", chunk_size=4, max_episode_steps=50)).close()
    assert held_render_devices() == ()


def test_the_context_outlives_the_camera_env_and_the_next_one_renders_the_same_frame():
    release_render_contexts()
    first = _first_frame(CAMERA)
    assert len(held_render_devices()) == 1  # the closed env's renderer is still held
    second = _first_frame(CAMERA)
    assert len(held_render_devices()) == 1  # one context per device, not one per env
    assert first.shape == (3, 64, 64) and first.float().std() > 0  # a rendered picture, not a blank
    torch.testing.assert_close(second, first, rtol=0, atol=0)


def test_hold_render_context_refuses_what_is_not_a_sapien_device():
    with pytest.raises(TypeError, match=r"device='cpu'.*sapien\.Device"):
        hold_render_context("cpu")
