"""envs/SO101ButtonSequence.yaml (``backend: so101_sim``) through the project's factory: SO101Env over
SO101SimBackend in the ManiSkill envs' stack, and renders only of the frames a policy consumes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import InitTracker

from recast_rl import keys
from recast_rl.envs.config import EnvConfig, load_env_config
from recast_rl.envs.experts import make_expert
from recast_rl.envs.factory import attach_policy, make_base_env, make_env
from recast_rl.envs.so101.env import SO101Env
from recast_rl.envs.so101.joints import JointTable
from recast_rl.envs.so101.sim_backend import SO101SimBackend, sim_task_for
from recast_rl.envs.transforms import ChunkedActions, ChunkStepCounter
from recast_rl.policy import RecastPolicy
from tests.support.chunk_policies import count_renders, succeed_from_step

H = 8
ONE_PRESS = {"task_kwargs": {"chunk_size": H, "sequence": ["orange"]}}  # ~30 env steps with the expert


def so101_config(obs_mode: str = "state", **overrides) -> EnvConfig:
    return load_env_config("SO101ButtonSequence", {"obs_mode": obs_mode, **overrides})


def spy_on_renders(backend: SO101SimBackend) -> list[bool]:
    """Record the ``render`` flag of every ``observe`` call (True when not given)."""
    flags: list[bool] = []
    original = backend.observe

    def observe(render: bool = True):
        flags.append(render)
        return original(render=render)

    backend.observe = observe
    return flags


def hold_chunk(td):
    """A chunk of H absolute targets that hold the arm where it is (LeRobot units)."""
    return td.set(keys.ACTION, td.get(keys.PROPRIO).expand(H, -1).clone())  # [H, 6]


def test_config_route_builds_so101env_over_the_sim_backend_in_lerobot_units():
    cfg = so101_config("state")
    env = make_base_env(cfg)
    try:
        assert isinstance(env, SO101Env) and isinstance(env.backend, SO101SimBackend)
        assert env.backend.task_id == cfg.task_id and env.backend.cameras == ()
        table = JointTable.for_arms()
        torch.testing.assert_close(env.action_spec.space.low, torch.as_tensor(table.lower, dtype=torch.float32))
        torch.testing.assert_close(env.action_spec.space.high, torch.as_tensor(table.upper, dtype=torch.float32))
        assert env.action_spec.space.high[0].item() == pytest.approx(110.0, abs=0.1)  # degrees, not radians
        env.set_seed(3)
        td = env.reset()
        assert td[keys.PROPRIO].shape == (6,) and td[keys.TASK_STATE].shape == (env.backend.task_state_dim,)
        radians = env.backend.sim.agent.robot.get_qpos()[0].double().numpy()
        np.testing.assert_allclose(td[keys.PROPRIO].numpy(), table.from_sim(radians), rtol=1e-5, atol=1e-4)
    finally:
        env.close()


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("robot", "panda", "'so101' with backend 'so101_sim'"),
        ("control_mode", "pd_joint_delta_pos", "'pd_joint_pos' with backend 'so101_sim'"),
        ("reward_mode", "dense", "'sparse' with backend 'so101_sim'"),
        ("instructions", ("a", "b"), "one text with backend 'so101_sim'"),
    ],
)
def test_so101_sim_config_refuses_what_so101env_cannot_honour(field, value, expected):
    with pytest.raises(ValueError) as err:
        so101_config(**{field: value})
    assert f"EnvConfig.{field}={tuple(value) if field == 'instructions' else value!r}" in str(err.value)
    assert expected in str(err.value)


def test_unknown_so101_task_is_refused_by_name():
    with pytest.raises(ValueError, match="task_id='PickCube-v1' has no simulated SO-101 task"):
        sim_task_for("PickCube-v1")
    assert sim_task_for("SO101ButtonSequence-v1") == "ButtonSequence-v1"


def test_make_env_stacks_the_chunk_transforms_and_the_policy_primer():
    cfg = so101_config("state", max_episode_steps=2 * H)
    env = make_env(cfg)
    policy = RecastPolicy.from_env(env, "tiny", chunk_size=H)
    attach_policy(env, cfg, policy)  # = make_env(cfg, policy), without building a second env
    try:
        names = [type(t) for t in env.transform]
        assert names[:3] == [ChunkStepCounter, ChunkedActions, InitTracker] and len(names) == 4
        flags = spy_on_renders(env.base_env.backend)
        rollout = env.rollout(3, policy)  # [2]: the episode limit ends it at the second call
        assert rollout["next", keys.STEP_COUNT].squeeze(-1).tolist() == [H, 2 * H]
        assert rollout["next", keys.TRUNCATED].squeeze(-1).tolist() == [False, True]
        assert rollout[keys.ACTION].shape == (2, H, 6) and rollout[keys.IS_INIT].squeeze(-1).tolist() == [True, False]
        assert flags == ([False] * (H - 1) + [True]) * 2  # one consumed frame per policy call
    finally:
        env.close()


def test_success_mid_chunk_renders_the_terminal_frame(monkeypatch):
    env = make_env(so101_config("state"))
    sim = env.base_env.backend.sim
    succeed_from_step(monkeypatch, sim, 3)  # success fires at env step 3 of the chunk
    try:
        flags = spy_on_renders(env.base_env.backend)
        out = env.step(hold_chunk(env.reset()))["next"]
        assert out[keys.STEP_COUNT].item() == 3 and out[keys.TERMINATED].item() and out[keys.SUCCESS].item()
        assert flags == [False, False, False, True]  # step 3 asked without, then rendered: it ends the episode
    finally:
        env.close()


def test_a_backend_without_the_render_flag_renders_every_step():
    class PlainObserve:  # the backend contract before the render flag: observe() takes nothing
        def __init__(self, backend):
            self.inner = backend
            self.calls = 0

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def observe(self):
            self.calls += 1
            return self.inner.observe()

    plain = PlainObserve(SO101SimBackend(cameras=()))
    env = SO101Env(plain)
    try:
        assert not env.skips_renders
        td = env.reset().set(keys.ACTION, torch.zeros(6)).set(keys.RENDER_MASK, torch.tensor(False))
        env.step(td)
        assert plain.calls == 1
    finally:
        env.close()


def test_expert_in_lerobot_units_solves_the_task_through_so101env():
    """The expert's radians, converted by the joint table, drive SO101Env to success."""
    env = make_base_env(so101_config("state", **ONE_PRESS))
    try:
        sim, table = env.backend.sim, env.joints
        expert = make_expert(env.backend.task_id)
        env.set_seed(0)
        td = env.reset()
        expert.reset(sim, seed=0)
        for _ in range(100):
            action = table.from_sim(expert.act(sim)[0].double().numpy())  # degrees, gripper 0-100
            td = env.step(td.set(keys.ACTION, torch.as_tensor(action, dtype=torch.float32)))["next"]
            if td[keys.DONE].item():
                break
        assert td[keys.SUCCESS].item() and not td[("safety", "clipped")].any()
        assert td[keys.PROPRIO][5].item() == pytest.approx(0.0, abs=1.0)  # jaws closed: 0 on the 0-100 scale
    finally:
        env.close()


@pytest.mark.slow  # the first wrist-camera render costs ~15-20 s under lavapipe
def test_rgb_mode_renders_the_wrist_camera_once_per_chunk_and_keeps_the_consumed_frame():
    """obs_mode=rgb: the wrist camera and proprio only, as on the arm; one render per policy call."""
    env = make_env(so101_config("rgb"))
    backend = env.base_env.backend
    assert backend.cameras == ("wrist",) and backend.task_state_dim == 0
    assert keys.TASK_STATE not in env.observation_spec
    assert env.observation_spec[keys.camera_key("wrist")].shape == (3, 64, 64)
    original = backend._render
    renders, restore = count_renders(backend)
    try:
        sweep = torch.zeros(H, 6)
        td = env.reset()
        sweep[:] = td[keys.PROPRIO]
        sweep[:, 0] += torch.arange(1, H + 1) * 3.0  # pan 3 degrees a step: every frame differs
        assert len(renders) == 1
        first = td[keys.camera_key("wrist")].clone()
        td = env.step(td.set(keys.ACTION, sweep))["next"]
        assert len(renders) == 2  # reset + the chunk's last step, not one per env step
        now = original()["wrist"]  # the sim is still at the chunk's last step
        torch.testing.assert_close(td[keys.camera_key("wrist")], torch.as_tensor(now))
        assert not torch.equal(td[keys.camera_key("wrist")], first)  # a new frame, not the reset's
    finally:
        restore()
        env.close()
