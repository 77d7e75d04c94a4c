"""evaluate_episodes on the real PushCube simulator (state obs, tiny policies, a real Collector): records in
seed order with consistent lengths / calls / success steps, drift, determinism, common scenes and noise
across policies, final states, frames, call traces, worker-count independence (slow) and refusals."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest
import torch
from mani_skill.utils.registration import REGISTERED_ENVS

from recast_rl import keys
from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import make_worker_env
from recast_rl.evaluation.conditions import RESET_EACH_CALL, SIMILAR_TASK
from recast_rl.evaluation.rollout import CallTrace, evaluate_episodes, flat_state
from recast_rl.policy import RecastPolicy

STATE_CFG = load_env_config("PushCube", {"obs_mode": "state"})  # 50 steps, chunk 8: <= 7 calls
ONE_CALL_CFG = dataclasses.replace(STATE_CFG, max_episode_steps=8)  # for refusals found at an episode's end
PUSHCUBE_SIZES = dict(action_dim=4, proprio_dim=12, task_state_dim=17)  # panda, pd_ee_delta_pos, state obs
SEEDS = [4, 5, 6]
SUCCESS_STEP = 12  # even seeds "succeed" at this env step (see _even_seeds_succeed)


class RecordingPolicy(RecastPolicy):
    """RecastPolicy that keeps what each call saw: (episode seed, is_init, task_state, flow_noise)."""

    def forward(self, tensordict):
        seen = getattr(self, "seen", None)
        if seen is not None:
            seen.append({
                "seed": int(tensordict.get(keys.EPISODE_SEED)),
                "is_init": bool(tensordict.get(keys.IS_INIT)),
                "task_state": tensordict.get(keys.TASK_STATE).clone(),
                "noise": tensordict.get(keys.FLOW_NOISE).clone(),
            })
        return super().forward(tensordict)


def _policy(seed=0, memory="shared", cls=RecordingPolicy, cfg=STATE_CFG):
    torch.manual_seed(seed)
    if cfg is STATE_CFG:
        policy = cls.from_preset("tiny", memory, chunk_size=cfg.chunk_size, **PUSHCUBE_SIZES)
        policy.seen = []
        return policy
    env = make_worker_env(cfg)
    try:
        policy = cls.from_env(env, "tiny", memory, chunk_size=cfg.chunk_size)
    finally:
        env.close()
    policy.seen = []
    return policy


def _even_seeds_succeed(mp: pytest.MonkeyPatch) -> None:
    """PushCube reports success from env step SUCCESS_STEP on in episodes of even seed (an untrained
    policy never succeeds); the episode then terminates there like a real success."""
    task_cls = REGISTERED_ENVS["PushCube-v1"].cls
    original = task_cls.evaluate

    def evaluate(self):
        info = original(self)
        even = int(np.asarray(self._episode_seed).reshape(-1)[0]) % 2 == 0
        info["success"] = (self.elapsed_steps >= SUCCESS_STEP) & even
        return info

    mp.setattr(task_cls, "evaluate", evaluate)


def _evaluate(policy, cfg=STATE_CFG, **kwargs):
    kwargs = {"task": "PushCube", "policy_label": "tiny", "episodes": len(SEEDS), "seed": SEEDS[0], **kwargs}
    return evaluate_episodes(policy, cfg, **kwargs)


def _reset_scenes(seeds, cfg=STATE_CFG) -> dict:
    """A raw env's first observation at each seed (one env, reseeded before each reset)."""
    env = make_worker_env(cfg)
    try:
        out = {}
        for seed in seeds:
            env.base_env.set_seed(seed)
            out[seed] = env.reset()
        return out
    finally:
        env.close()


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def runs(_one_torch_thread):
    """Policy A twice, policy B, and A under another noise seed, on the same seeds (success patched)."""
    a, b = _policy(0), _policy(1)
    out = {"a": a, "b": b}
    with pytest.MonkeyPatch.context() as mp:
        _even_seeds_succeed(mp)
        trace, final_states, finished = CallTrace(), {}, []
        out["records"] = _evaluate(a, trace=trace, final_states=final_states, on_episode=finished.append)
        out |= {"trace": trace, "final_states": final_states, "finished": finished, "seen_a": a.seen}
        a.seen = []
        again = CallTrace()
        out["records_again"] = _evaluate(a, trace=again)
        out |= {"trace_again": again, "seen_again": a.seen}
        out["records_b"] = _evaluate(b)
        out["seen_b"] = b.seen
        a.seen = []
        out["records_noise1"] = _evaluate(a, noise_seed=1)
        out["seen_noise1"] = a.seen
    return out


def test_records_in_seed_order_with_consistent_counts(runs):
    records = runs["records"]
    assert [r.episode_seed for r in records] == SEEDS
    for r in records:
        assert (r.policy, r.condition, r.task, r.step_limit) == ("tiny", "full", "PushCube", 50)
        assert 1 <= r.length <= 50
        assert r.calls == math.ceil(r.length / STATE_CFG.chunk_size)
        assert (r.first_success_step is not None) == r.success
        assert r.instruction in STATE_CFG.instructions
        if r.episode_seed % 2 == 0:  # patched success: the episode stops at that step
            assert (r.success, r.length, r.first_success_step, r.failure, r.calls) == (True, 12, 12, "none", 2)
            assert r.ncs == pytest.approx(12 / 50)
        else:
            assert (r.success, r.length, r.failure, r.calls, r.ncs) == (False, 50, "timeout", 7, 1.0)
    assert sorted(r.episode_seed for r in runs["finished"]) == SEEDS  # on_episode saw every counted record


def test_drift_is_the_distance_of_each_written_state_from_w0(runs):
    policy, records, trace = runs["a"], runs["records"], runs["trace"]
    w0 = flat_state(policy.initial_state(1))[0]  # [S]
    start = 0
    for r in records:
        states = trace.states[start:start + r.calls]
        start += r.calls
        assert len(r.drift) == r.calls and all(d > 0 for d in r.drift)
        # the state call k + 1 read is the one call k wrote: its distance from W_0 is drift[k]
        for k in range(r.calls - 1):
            assert r.drift[k] == pytest.approx(float((states[k + 1] - w0).norm().detach()), rel=1e-5)
        final = flat_state(runs["final_states"][r.episode_seed].unsqueeze(0))[0]
        assert r.drift[-1] == pytest.approx(float((final - w0).norm().detach()), rel=1e-5)
    assert start == len(trace.states)


def test_trace_lists_every_counted_call(runs):
    records, trace = runs["records"], runs["trace"]
    w0 = flat_state(runs["a"].initial_state(1))[0]
    assert trace.episode == [r.episode_seed for r in records for _ in range(r.calls)]
    assert trace.call == [k for r in records for k in range(r.calls)]
    assert trace.task == ["PushCube"] * len(trace.states)
    assert trace.progress == [-1] * len(trace.states)  # PushCube publishes no progress
    assert all(s.shape == w0.shape and s.dtype == torch.float32 for s in trace.states)
    for i, call in enumerate(trace.call):
        assert torch.equal(trace.states[i], w0) == (call == 0)  # every episode starts from W_0
    assert sorted(runs["final_states"]) == SEEDS


def test_the_same_evaluation_twice_is_identical(runs):
    assert [r.to_dict() for r in runs["records_again"]] == [r.to_dict() for r in runs["records"]]
    assert len(runs["trace_again"].states) == len(runs["trace"].states)
    for s, t in zip(runs["trace"].states, runs["trace_again"].states, strict=True):
        assert torch.equal(s, t)
    for s, t in zip(runs["seen_a"], runs["seen_again"], strict=True):
        assert torch.equal(s["noise"], t["noise"]) and torch.equal(s["task_state"], t["task_state"])


def test_the_chunk_inside_the_env_gives_the_same_evaluation(runs):
    """chunk_execution="env" (the main job's setting): the same records, and the policy sees the same inputs
    (seed, is_init, task state, noise) call for call, as with the transform stack."""
    policy = runs["a"]
    policy.seen = []
    with pytest.MonkeyPatch.context() as mp:
        _even_seeds_succeed(mp)  # the successes end episodes inside a chunk (env step 12 of a 16-step call pair)
        records = _evaluate(policy, cfg=dataclasses.replace(STATE_CFG, chunk_execution="env"))
    assert [r.to_dict() for r in records] == [r.to_dict() for r in runs["records"]]
    assert len(policy.seen) == len(runs["seen_a"])
    for s, t in zip(runs["seen_a"], policy.seen, strict=True):
        assert (s["seed"], s["is_init"]) == (t["seed"], t["is_init"])
        assert torch.equal(s["noise"], t["noise"]) and torch.equal(s["task_state"], t["task_state"])


def test_policies_meet_the_same_scenes_and_noise(runs):
    seen_a, seen_b = runs["seen_a"], runs["seen_b"]
    # (the collector may start an episode past the quota, seed 7 here: it is discarded, not counted)
    starts_a = {s["seed"]: s["task_state"] for s in seen_a if s["is_init"] and s["seed"] in SEEDS}
    starts_b = {s["seed"]: s["task_state"] for s in seen_b if s["is_init"] and s["seed"] in SEEDS}
    assert sorted(starts_a) == sorted(starts_b) == SEEDS
    raw = _reset_scenes(SEEDS)
    for seed in SEEDS:
        assert torch.equal(starts_a[seed], starts_b[seed])
        assert torch.equal(starts_a[seed], raw[seed].get(keys.TASK_STATE))  # the seed's own scene
    assert not torch.equal(starts_a[SEEDS[0]], starts_a[SEEDS[1]])
    # common noise: the k-th call of an episode gets the same flow_noise under both policies
    noise_a = _noise_by_call(seen_a)
    noise_b = _noise_by_call(seen_b)
    shared = set(noise_a) & set(noise_b)
    assert {(seed, 0) for seed in SEEDS} <= shared and len(shared) >= 3 * 2
    for key in shared:
        assert torch.equal(noise_a[key], noise_b[key])
    assert not torch.equal(noise_a[SEEDS[0], 0], noise_a[SEEDS[0], 1])
    # ... and the policies differ, so their outcomes can too
    assert runs["records_b"][1].drift != runs["records"][1].drift


def test_another_noise_seed_changes_the_noise_not_the_scenes(runs):
    noise_0, noise_1 = _noise_by_call(runs["seen_a"]), _noise_by_call(runs["seen_noise1"])
    for seed in SEEDS:
        assert not torch.equal(noise_0[seed, 0], noise_1[seed, 0])
    starts_1 = {s["seed"]: s["task_state"] for s in runs["seen_noise1"] if s["is_init"]}
    for s in runs["seen_a"]:
        if s["is_init"]:
            assert torch.equal(s["task_state"], starts_1[s["seed"]])


def _noise_by_call(seen):
    out, call = {}, 0
    for s in seen:
        call = 0 if s["is_init"] else call + 1
        out[s["seed"], call] = s["noise"]
    return out


def test_matched_base_has_no_drift_and_no_trace():
    base = _policy(0, "none")
    records = _evaluate(base, episodes=1)
    assert len(records) == 1 and records[0].drift == [] and records[0].calls == 7
    with pytest.raises(ValueError, match="fast state"):
        _evaluate(base, ONE_CALL_CFG, episodes=1, trace=CallTrace())


def test_matched_base_refuses_final_states():
    with pytest.raises(ValueError, match="fast state"):
        _evaluate(_policy(0, "none"), ONE_CALL_CFG, episodes=1, final_states={})


def test_reset_each_call_reads_w0_at_every_call():
    policy = _policy(0)
    trace = CallTrace()
    records = _evaluate(policy, episodes=1, condition=RESET_EACH_CALL, trace=trace)
    w0 = flat_state(policy.initial_state(1))[0]
    assert records[0].condition == RESET_EACH_CALL and len(trace.states) == records[0].calls == 7
    assert all(torch.equal(s, w0) for s in trace.states)
    assert len(records[0].drift) == 7 and all(d > 0 for d in records[0].drift)


def test_imported_state_is_read_at_the_first_call(runs):
    policy = _policy(0)
    imported = runs["final_states"][SEEDS[1]]
    trace = CallTrace()
    _evaluate(policy, episodes=2, condition=SIMILAR_TASK, imported_state=imported, trace=trace)
    flat = flat_state(imported.unsqueeze(0))[0]
    for i, call in enumerate(trace.call):
        assert torch.equal(trace.states[i], flat) == (call == 0)


@pytest.mark.slow  # the process's first camera env starts the renderer: 8-18 s on the shared CPUs
def test_frames_one_per_call_plus_the_reset_frame():
    cfg = load_env_config("PushCube", {"obs_mode": "rgb+state", "max_episode_steps": 20})  # 3 calls
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", action_dim=4, cameras=("base_camera",), image_size=cfg.camera_size,
                                      proprio_dim=12, task_state_dim=17, chunk_size=8)
    frames = {}
    records = _evaluate(policy, cfg, episodes=1, seed=2, frames=frames)
    assert sorted(frames) == [2]
    video = frames[2]
    assert records[0].calls == 3
    assert video.dtype == torch.uint8 and video.shape == (records[0].calls + 1, 3, *cfg.camera_size)
    reset = _reset_scenes([2], cfg)[2]
    camera = sorted(reset.get(keys.IMAGES).keys())[0]
    assert torch.equal(video[0], reset.get((keys.IMAGES, camera)))  # the seed's first frame
    assert not torch.equal(video[0], video[-1])  # the arm moved


def test_frames_need_a_camera():
    with pytest.raises(ValueError, match="no camera"):
        _evaluate(_policy(0), ONE_CALL_CFG, episodes=1, frames={})


def test_trace_records_task_progress_on_button_sequence():
    cfg = load_env_config("ButtonSequence-T1", {"obs_mode": "state", "max_episode_steps": 40})  # 5 calls
    policy = _policy(0, cfg=cfg, cls=RecastPolicy)
    trace = CallTrace()
    records = evaluate_episodes(policy, cfg, task="ButtonSequence-T1", policy_label="tiny", episodes=1, seed=0,
                                trace=trace)
    assert len(trace.progress) == records[0].calls == math.ceil(records[0].length / 8) == 5
    assert all(0 <= p <= 3 for p in trace.progress)  # T1 has three presses
    assert records[0].instruction == "press orange once, then blue twice"


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(episodes=0), "episodes=0"),
    (dict(episodes=2, num_workers=3), r"num_workers=3 > episodes=2"),
    (dict(episodes=1, num_workers=-1), "num_workers=-1"),
])
def test_refuses_bad_counts(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _evaluate(_policy(0), **kwargs)


def test_refuses_a_policy_of_another_chunk_size():
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=12, task_state_dim=17)  # chunk 4
    with pytest.raises(ValueError, match="chunk_size=4 differs from the env config's chunk_size=8"):
        _evaluate(policy, episodes=1)


@pytest.mark.slow
def test_two_workers_give_the_records_of_one():
    policy = _policy(0, cls=RecastPolicy)
    one = _evaluate(policy, episodes=3, seed=20)
    two = _evaluate(policy, episodes=3, seed=20, num_workers=2)  # quotas [2, 1]
    assert [r.episode_seed for r in two] == [20, 21, 22]
    # the policy batch is [2] instead of [1]: float reductions may differ in the last bits (seen: 3e-8 in drift)
    for a, b in zip(one, two, strict=True):
        assert {**a.to_dict(), "drift": None} == {**b.to_dict(), "drift": None}
        assert b.drift == pytest.approx(a.drift, rel=1e-5)


class ConstantActionPolicy(RecastPolicy):
    """Every action entry at ``value`` (5.0: outside the delta controller's [-1, 1]; an untrained policy's
    actions leave it too, from the flow noise)."""

    value = 5.0

    def forward(self, tensordict):
        tensordict = super().forward(tensordict)
        return tensordict.set(keys.ACTION, torch.full_like(tensordict.get(keys.ACTION), self.value))


class InBoundsPolicy(ConstantActionPolicy):
    value = 0.5


def test_an_evaluation_with_out_of_bounds_actions_warns_once_with_the_count(caplog):
    from recast_rl.train.closed_loop import closed_loop_success

    with caplog.at_level(logging.DEBUG):
        closed_loop_success(STATE_CFG, _policy(cls=ConstantActionPolicy), episodes=3, seed=SEEDS[0])
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING and "bounds" in r.getMessage()]
    per_episode = STATE_CFG.max_episode_steps * PUSHCUBE_SIZES["action_dim"]  # every entry of every step
    assert warnings == [
        "closed-loop evaluation on PushCube: 3 of 3 episodes had actions outside the action bounds, "
        f"{3 * per_episode} entries clipped in all (each episode's count is its record's clipped_actions)"
    ]


def test_records_count_the_clipped_action_entries_of_their_episode():
    out_of_bounds = _evaluate(_policy(cls=ConstantActionPolicy))
    assert [r.clipped_actions for r in out_of_bounds] == [r.length * PUSHCUBE_SIZES["action_dim"]
                                                          for r in out_of_bounds]
    assert [r.clipped_actions for r in _evaluate(_policy(cls=InBoundsPolicy))] == [0] * len(SEEDS)
