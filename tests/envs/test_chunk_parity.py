"""The make_env stack's fast paths (ChunkedActions' in-place action writes and reward sum, ManiSkillEnv's
TCP position from the task's extra obs) give what the straightforward stack gives: torchrl's own
StepCounter + MultiAction over the same base env, step for step."""

from __future__ import annotations

import torch
from torchrl.envs import Compose, InitTracker, MultiAction, StepCounter, TransformedEnv

from recast_rl import keys
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.factory import make_base_env, make_env
from recast_rl.envs.maniskill import CLIPPED_KEY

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
