"""Evaluation cut into shards (recast_rl/evaluation/shards.py): the seed ranges, and a suite run over a pool
of two spawned processes, with its first episodes rendered for videos, giving exactly the records and probe
traces of the same suite in this process without videos (the real PushCube and ButtonSequence simulators,
tiny random policies)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from recast_rl.envs.config import load_env_config
from recast_rl.evaluation.conditions import FULL, RESET_EACH_CALL
from recast_rl.evaluation.rollout import CallTrace
from recast_rl.evaluation.shards import run_shards, seed_ranges
from recast_rl.evaluation.suite import LoadedPolicy, run_suite, video_key
from recast_rl.policy import RecastPolicy


@pytest.mark.parametrize(("episodes", "parts", "expected"), [
    (50, 2, [(100, 25), (125, 25)]),
    (5, 2, [(100, 3), (103, 2)]),
    (7, 3, [(100, 3), (103, 2), (105, 2)]),
    (2, 4, [(100, 1), (101, 1)]),  # never an empty range
    (3, 1, [(100, 3)]),
])
def test_seed_ranges_cover_the_seeds_once_in_order(episodes, parts, expected):
    ranges = seed_ranges(100, episodes, parts)
    assert ranges == expected
    assert [s for first, n in ranges for s in range(first, first + n)] == list(range(100, 100 + episodes))


@pytest.mark.parametrize(("args", "match"), [((0, 0, 2), "episodes=0"), ((0, 3, 0), "parts=0")])
def test_seed_ranges_refuse_empty_counts(args, match):
    with pytest.raises(ValueError, match=match):
        seed_ranges(*args)


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(processes=-1), r"processes=-1 is invalid: expected an int >= 0"),
    (dict(processes=True), r"processes=True is invalid"),
    (dict(processes=2, threads=0), r"threads=0 is invalid: expected an int >= 1"),
])
def test_run_shards_refuses_a_bad_process_count(kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_shards([], [], {}, **kwargs)


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(videos=-1, frames={}), r"videos=-1 is invalid: expected an int >= 0"),
    (dict(videos=True, frames={}), r"videos=True is invalid"),
    (dict(videos=1), r"videos=1 needs a frames dict"),
])
def test_run_suite_refuses_a_bad_video_request(kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_suite([], {}, episodes=1, seed=0, **kwargs)


def _loaded(label: str, memory: str, seed: int, cfg) -> LoadedPolicy:
    torch.manual_seed(seed)
    policy = RecastPolicy.from_preset("tiny", memory, chunk_size=cfg.chunk_size, action_dim=4, proprio_dim=12,
                                      task_state_dim=cfg.pad_to["task_state"])
    return LoadedPolicy(label, f"{label}.ckpt", policy.eval(), seed, {})


def test_two_processes_give_the_records_and_traces_of_one():
    pad = {"task_state": 32}
    tasks = {
        "PushCube": dataclasses.replace(load_env_config("PushCube", {"obs_mode": "state"}), max_episode_steps=16,
                                        pad_to=pad),
        "T1": dataclasses.replace(load_env_config("ButtonSequence-T1", {"obs_mode": "state"}), max_episode_steps=24,
                                  pad_to=pad),
    }
    cfg = tasks["PushCube"]
    policies = [_loaded("base", "none", 0, cfg), _loaded("recast", "shared", 1, cfg)]
    runs, frames = {}, {}
    for processes, videos in ((0, 0), (2, 1)):  # two processes, and the first Full episodes rendered for videos
        traces: dict[str, CallTrace] = {}
        seen = []
        records = run_suite(policies, tasks, episodes=3, seed=40, processes=processes,
                            conditions=[FULL, RESET_EACH_CALL], traces=traces, on_episode=seen.append,
                            videos=videos, frames=frames)
        runs[processes] = (records, traces, seen)
    (one, one_traces, one_seen), (two, two_traces, two_seen) = runs[0], runs[2]
    # the video episodes are evaluation episodes: seed 40 of every (policy, task) under Full, one frame per call
    assert sorted(frames) == sorted((label, f"{label}.ckpt", FULL, task, 40) for label in ("base", "recast")
                                    for task in tasks)
    for r in two:
        if video_key(r) in frames:
            clip = frames[video_key(r)]
            assert clip.dtype == torch.uint8 and clip.shape == (r.calls + 1, 3, 128, 128)
            assert clip.float().std() > 0  # a rendered scene, not a blank buffer
    order = [(r.policy, r.condition, r.task) for r in one]
    assert order == [("base", FULL, "PushCube")] * 3 + [("base", FULL, "T1")] * 3 + [
        ("recast", FULL, "PushCube")] * 3 + [("recast", FULL, "T1")] * 3 + [
        ("recast", RESET_EACH_CALL, "PushCube")] * 3 + [("recast", RESET_EACH_CALL, "T1")] * 3
    assert [r.episode_seed for r in one] == [40, 41, 42] * 6
    assert [r.to_dict() for r in two] == [r.to_dict() for r in one]  # drift included: the policy batch is [1] in both
    assert sorted(r.episode_seed for r in two_seen) == sorted(r.episode_seed for r in one_seen)
    assert set(one_traces) == set(two_traces) == {"recast.ckpt"}  # Full on the task that publishes progress only
    a, b = one_traces["recast.ckpt"], two_traces["recast.ckpt"]
    assert (a.progress, a.call, a.episode, a.task) == (b.progress, b.call, b.episode, b.task)
    assert a.episode == sorted(a.episode) and set(a.task) == {"T1"}
    assert all(torch.equal(x, y) for x, y in zip(a.states, b.states, strict=True))
