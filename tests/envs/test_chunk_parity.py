"""The make_env stack's fast paths (ChunkedActions' in-place action writes and reward sum, ManiSkillEnv's
TCP position from the task's extra obs) give what the straightforward stack gives: torchrl's own
StepCounter + MultiAction over the same base env, step for step. And the chunk run inside the env
(``chunk_execution="env"``, ChunkedManiSkillEnv) gives what the transform stack gives, call for call."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose, InitTracker, MultiAction, StepCounter, TransformedEnv

from recast_rl import keys
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.factory import make_base_env, make_env
from recast_rl.envs.maniskill import CLIPPED_KEY
from tests.support.chunk_policies import count_renders, succeed_from_step

H, MAX_STEPS, CALLS = 4, 6, 5  # the episode truncates inside its second chunk


def _rollout(env: TransformedEnv, chunks: torch.Tensor) -> list[dict]:
    env.set_seed(7)
    td = env.reset()
    out = []
    for chunk in chunks:
        current, td = env.step_and_maybe_reset(td.set(keys.ACTION, chunk))
        out.append(current.exclude(keys.ACTION).to_dict())
    return out


def _assert_same(a: object, b: object, where: tuple = ()) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(map(str, a)) == sorted(map(str, b)), where
        for key in a:
            _assert_same(a[key], b[key], (*where, key))
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, (*where, i))
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), (where, a, b)
    else:
        assert a == b, where


def test_chunk_stack_matches_plain_multiaction():
    cfg = EnvConfig(task_id="PushCube-v1", obs_mode="state", chunk_size=H, max_episode_steps=MAX_STEPS,
                    instructions=("a", "b"))
    fast = make_env(cfg)
    plain = TransformedEnv(make_base_env(cfg), Compose(StepCounter(max_steps=MAX_STEPS),
                                                       MultiAction(reward_aggregation="sum"), InitTracker()))
    # some entries outside the action box: the clip counter is part of what must agree
    chunks = torch.rand(CALLS, H, 4, generator=torch.Generator().manual_seed(0)) * 2.4 - 1.2
    try:
        got, want = _rollout(fast, chunks), _rollout(plain, chunks)
        assert any(bool(step["next"][keys.TRUNCATED]) for step in want)  # the mid-chunk done was exercised
        assert any(int(step["next"][CLIPPED_KEY[0]][CLIPPED_KEY[1]]) > 0 for step in want)
        _assert_same(got, want)
    finally:
        fast.close()
        plain.close()


def test_proprio_tcp_position_is_the_live_pose():
    env = make_base_env(EnvConfig(task_id="PickCube-v1", obs_mode="state"))
    try:
        assert env._tcp_in_extra  # PickCube's extra obs holds tcp_pose: proprio reads it from there
        td = env.reset()
        for _ in range(3):
            td = env.step(td.set(keys.ACTION, torch.full((4,), 0.5)))["next"]
        qpos = env._sim.agent.robot.get_qpos()[0]
        expected = torch.cat([qpos, env._sim.agent.tcp_pose.p[0]]).float()
        assert torch.equal(td.get(keys.PROPRIO), expected)
    finally:
        env.close()


def _both_executions(**fields) -> tuple[TransformedEnv, TransformedEnv]:
    """make_env of the same config with the chunk run inside the env and by the transforms."""
    return (make_env(EnvConfig(**fields, chunk_execution="env")),
            make_env(EnvConfig(**fields, chunk_execution="transform")))


def test_chunks_in_env_match_the_transform_stack():
    """chunk_execution="env" (ChunkedManiSkillEnv) gives the transform stack's entries call for call: a
    truncation inside a chunk, clipped actions, resets, drawn instructions, padded observations."""
    native, stack = _both_executions(task_id="PushCube-v1", obs_mode="state", chunk_size=H, reward_mode="dense",
                                     max_episode_steps=MAX_STEPS, instructions=("a", "b"), pad_to={"task_state": 40})
    chunks = torch.rand(CALLS, H, 4, generator=torch.Generator().manual_seed(0)) * 2.4 - 1.2
    try:
        assert [type(t).__name__ for t in native.transform] == ["PadFeatures", "InitTracker"]
        # the action, observation, done and reward specs; the transform stack's state spec also holds
        # StepCounter's step_count (an input it reads back), which the env keeps itself
        assert native.action_spec == stack.action_spec
        assert native.observation_spec == stack.observation_spec
        assert native.full_done_spec == stack.full_done_spec and native.reward_spec == stack.reward_spec
        got, want = _rollout(native, chunks), _rollout(stack, chunks)
        assert sum(bool(step["next"][keys.TRUNCATED]) for step in want) >= 2  # truncated inside a chunk, twice
        assert any(int(step["next"][CLIPPED_KEY[0]][CLIPPED_KEY[1]]) > 0 for step in want)
        assert len({float(step["next"][keys.REWARD]) for step in want}) == CALLS  # dense: the sums differ
        _assert_same(got, want)
    finally:
        native.close()
        stack.close()


def test_chunks_in_env_stop_at_a_success_and_render_its_frame(monkeypatch):
    """Success from env step 3 of every episode (H = 4): each chunk that reaches it stops there, with the
    same observation, camera frame, reward sum and step count as the transform stack; one render per call."""
    native, stack = _both_executions(task_id="PickCube-v1", obs_mode="rgb", chunk_size=H, max_episode_steps=100)
    for env in (native, stack):
        succeed_from_step(monkeypatch, env.base_env._sim, 3)
    calls, restore = count_renders(native.base_env)
    sweep = torch.zeros(CALLS, H, 4)
    sweep[..., 2] = 1.0  # the arm moves up every step: every frame differs
    try:
        got, want = _rollout(native, sweep), _rollout(stack, sweep)
        assert all(bool(step["next"][keys.TERMINATED]) and int(step["next"][keys.STEP_COUNT]) == 3 for step in want)
        # the one difference: a chunk in which every env finished takes TorchRL's skipped-step path, whose
        # "next" copies the root's is_init (True: each call here starts an episode); the env's own step
        # reports False, as after any step. Nothing reads ("next", "is_init"): the policy reads the root's.
        for step in got:
            assert not bool(step["next"].pop(keys.IS_INIT))
        for step in want:
            assert bool(step["next"].pop(keys.IS_INIT))
        _assert_same(got, want)
        assert len(calls) == 1 + 2 * CALLS  # the first reset, then each call's terminal frame and the reset after it
    finally:
        restore()
        native.close()
        stack.close()


@pytest.mark.slow  # ~10 s: the worker imports torch + ManiSkill
def test_chunks_in_env_run_in_parallel_workers():
    """make_env(num_workers=1): the worker runs ChunkedManiSkillEnv and gives what it gives in this process."""
    fields = dict(task_id="PushCube-v1", obs_mode="state", chunk_size=H, max_episode_steps=MAX_STEPS,
                  chunk_execution="env")
    chunks = torch.rand(3, H, 4, generator=torch.Generator().manual_seed(1)) * 2 - 1
    local, parallel = make_env(EnvConfig(**fields)), make_env(EnvConfig(**fields), num_workers=1)
    try:
        want = _rollout(local, chunks)
        got = _rollout(parallel, chunks[:, None])  # [calls, 1 worker, H, d_a]
        for a, b in zip(got, want, strict=True):
            for key in (keys.PROPRIO, keys.TASK_STATE, keys.REWARD, keys.STEP_COUNT, keys.TRUNCATED):
                assert torch.equal(torch.as_tensor(a["next"][key])[0], torch.as_tensor(b["next"][key])), key
    finally:
        local.close()
        parallel.close()


def test_chunks_in_env_refuse_bad_chunks_and_configs_they_cannot_run():
    env = make_env(EnvConfig(task_id="PushCube-v1", chunk_size=H, max_episode_steps=MAX_STEPS,
                             chunk_execution="env"))
    try:
        td = env.reset()
        with pytest.raises(ValueError, match=r"'action' has shape \[3, 4\]; expected \[4, 4\].*nothing was stepped"):
            env.step(td.set(keys.ACTION, torch.zeros(H - 1, 4)))
        bad = torch.zeros(H, 4)
        bad[2, 1] = float("nan")
        with pytest.raises(ValueError, match="non-finite"):
            env.step(td.set(keys.ACTION, bad))
        assert int(env.base_env._sim.elapsed_steps) == 0
    finally:
        env.close()
    with pytest.raises(ValueError, match=r"EnvConfig.chunk_execution.*'sideways'"):
        EnvConfig(task_id="PushCube-v1", chunk_execution="sideways")
    with pytest.raises(ValueError, match=r"EnvConfig.chunk_execution.*num_envs=2"):
        EnvConfig(task_id="PushCube-v1", backend="physx_cuda", num_envs=2, chunk_execution="env")
    with pytest.raises(ValueError, match=r"EnvConfig.chunk_execution.*so101_sim"):
        EnvConfig(task_id="SO101ButtonSequence-v1", backend="so101_sim", robot="so101", control_mode="pd_joint_pos",
                  chunk_execution="env")
    with pytest.raises(ValueError, match="custom base env steps one action at a time"):
        make_env(EnvConfig(task_id="PushCube-v1", chunk_execution="env"), base_env=lambda cfg: make_base_env(cfg))
