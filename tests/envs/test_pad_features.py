"""pad_to / PadFeatures on the real PushCube env (values, zeros, specs, refusals) and attach_policy's check of
the policy's observation widths."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import ExcludeTransform, TransformedEnv

from recast_rl import keys
from recast_rl.envs.config import EnvConfig, load_env_config
from recast_rl.envs.factory import attach_policy, make_env, make_worker_env, require_policy_observation_widths
from recast_rl.envs.transforms import PadFeatures
from recast_rl.policy import RecastPolicy
from tests.support.threads import one_torch_thread  # noqa: F401 (autouse fixture)
from tests.support.toy_env import ToyEnv

TASK_STATE, PROPRIO = 17, 12  # PushCube state widths (panda, pd_ee_delta_pos)



def _cfg(pad_to=None, pad_offset=None):
    return load_env_config("PushCube", {"obs_mode": "state", "pad_to": pad_to or {}, "pad_offset": pad_offset or {}})


def _reset_and_step(env, seed):
    env.base_env.set_seed(seed)
    reset = env.reset()
    action = torch.linspace(-1, 1, 8 * 4).reshape(8, 4)
    step = env.step(reset.clone().set(keys.ACTION, action))
    return reset, step["next"]


def test_padded_observations_equal_the_unpadded_ones_then_zeros():
    plain = make_worker_env(_cfg())
    padded = make_worker_env(_cfg({"task_state": 32, "proprio": 20}))
    try:
        spec = padded.observation_spec
        assert spec[keys.TASK_STATE].shape == (32,) and spec[keys.PROPRIO].shape == (20,)
        assert plain.observation_spec[keys.TASK_STATE].shape == (TASK_STATE,)
        for (a, b) in zip(_reset_and_step(plain, 3), _reset_and_step(padded, 3), strict=True):
            for key, width, pad in ((keys.TASK_STATE, TASK_STATE, 32), (keys.PROPRIO, PROPRIO, 20)):
                short, long = a.get(key), b.get(key)
                assert long.shape == (pad,) and long.dtype == short.dtype
                assert torch.equal(long[:width], short)
                assert torch.equal(long[width:], torch.zeros(pad - width))
            assert spec[keys.TASK_STATE].is_in(b.get(keys.TASK_STATE)) and spec[keys.PROPRIO].is_in(b.get(keys.PROPRIO))
        assert not torch.equal(a.get(keys.TASK_STATE), _reset_and_step(plain, 4)[0].get(keys.TASK_STATE))
    finally:
        plain.close()
        padded.close()


def test_pad_to_one_key_leaves_the_other():
    env = make_worker_env(_cfg({"task_state": 24}))
    try:
        td = env.reset()
        assert td.get(keys.TASK_STATE).shape == (24,) and td.get(keys.PROPRIO).shape == (PROPRIO,)
    finally:
        env.close()


def test_pad_to_narrower_than_the_observation_is_refused():
    env = make_worker_env(_cfg({"task_state": 8}))
    try:
        with pytest.raises(ValueError, match=r"pad_to\['task_state'\]=8 with offset 0 but the env's task_state "
                                             r"has width 17"):
            env.observation_spec  # noqa: B018 (the spec transform raises)
    finally:
        env.close()


def test_pad_offset_places_the_values_at_their_columns():
    plain = make_worker_env(_cfg())
    shifted = make_worker_env(_cfg({"task_state": 32}, {"task_state": 10}))
    try:
        plain.base_env.set_seed(5)
        shifted.base_env.set_seed(5)
        a, b = plain.reset(), shifted.reset()
        long = b.get(keys.TASK_STATE)
        assert long.shape == (32,)
        assert torch.equal(long[10:10 + TASK_STATE], a.get(keys.TASK_STATE))
        assert torch.equal(long[:10], torch.zeros(10)) and torch.equal(long[10 + TASK_STATE:], torch.zeros(5))
    finally:
        plain.close()
        shifted.close()


def test_pad_offset_past_the_width_is_refused():
    env = make_worker_env(_cfg({"task_state": 20}, {"task_state": 10}))  # 10 + 17 > 20
    try:
        with pytest.raises(ValueError, match=r"pad_to\['task_state'\]=20 with offset 10 but .* width 17"):
            env.observation_spec  # noqa: B018
    finally:
        env.close()


@pytest.mark.parametrize(("pad_to", "pad_offset", "shown"), [
    ({"task_state": 32}, {"proprio": 2}, "proprio"),  # not a pad_to field
    ({"task_state": 32}, {"task_state": 32}, "32"),  # past the width
    ({"task_state": 32}, {"task_state": -1}, "-1"),
    ({}, {"task_state": 0}, "task_state"),
])
def test_env_config_refuses_bad_pad_offset(pad_to, pad_offset, shown):
    with pytest.raises(ValueError, match=rf"EnvConfig\.pad_offset.*{shown}.*fields of pad_to"):
        EnvConfig(task_id="PushCube-v1", pad_to=pad_to, pad_offset=pad_offset)


def test_pad_features_refuses_a_key_the_env_does_not_observe():
    env = TransformedEnv(ToyEnv((5,)), PadFeatures({"depth": 4}))
    with pytest.raises(KeyError, match="pad_to names 'depth', which this env does not observe"):
        env.observation_spec  # noqa: B018


@pytest.mark.parametrize(("pad_to", "shown"), [
    ({"bogus": 3}, "bogus"), ({"task_state": 0}, "0"), ({"proprio": 2.5}, "2.5"), ({"task_state": "32"}, "32"),
])
def test_env_config_refuses_bad_pad_to(pad_to, shown):
    with pytest.raises(ValueError, match=rf"EnvConfig\.pad_to.*{shown}.*'proprio', 'task_state'"):
        EnvConfig(task_id="PushCube-v1", pad_to=pad_to)


def test_env_config_pad_to_from_yaml_overrides():
    assert _cfg({"task_state": 32}).pad_to == {"task_state": 32}
    assert _cfg().pad_to == {}


def _policy(task_state_dim, proprio_dim=PROPRIO):
    torch.manual_seed(0)
    return RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=proprio_dim, task_state_dim=task_state_dim,
                                    chunk_size=8)


def test_attach_policy_refuses_other_widths_and_suggests_pad_to():
    cfg = _cfg()
    env = make_env(cfg)
    try:
        with pytest.raises(ValueError, match=r"expects task_state of width 32, the env observes width 17; "
                                             r"set the env config's pad_to: \{task_state: 32\}"):
            attach_policy(env, cfg, _policy(32))
        with pytest.raises(ValueError, match=r"expects proprio of width 16, .*pad_to: \{proprio: 16\}"):
            attach_policy(env, cfg, _policy(TASK_STATE, proprio_dim=16))
    finally:
        env.close()
    padded_cfg = _cfg({"task_state": 32})
    padded = make_env(padded_cfg)
    try:
        with pytest.raises(ValueError, match=r"expects task_state of width 17, the env observes width 32$"):
            attach_policy(padded, padded_cfg, _policy(TASK_STATE))  # narrower policy: padding cannot help
    finally:
        padded.close()


def test_a_policy_of_the_padded_width_runs_on_the_padded_env():
    cfg = _cfg({"task_state": 32})
    policy = _policy(32).eval()
    env = make_env(cfg, policy)
    try:
        with torch.no_grad():
            rollout = env.rollout(2, policy)
        assert rollout.get(keys.TASK_STATE).shape == (2, 32)
        assert rollout.get(keys.ACTION).shape == (2, 8, 4)
        assert torch.equal(rollout.get(keys.TASK_STATE)[:, TASK_STATE:], torch.zeros(2, 32 - TASK_STATE))
    finally:
        env.close()


def test_width_check_refuses_an_unobserved_key():
    env = TransformedEnv(ToyEnv((5,)), ExcludeTransform(keys.TASK_STATE))
    policy = RecastPolicy.from_preset("tiny", action_dim=3, proprio_dim=5, task_state_dim=4)
    with pytest.raises(ValueError, match=r"reads 'task_state' \(width 4\) but the env does not observe it"):
        require_policy_observation_widths(env, policy)
    require_policy_observation_widths(TransformedEnv(ToyEnv((5,))), policy)  # matching widths pass
