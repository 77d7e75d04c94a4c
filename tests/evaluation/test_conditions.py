"""State conditions through real TorchRL rollouts (ToyEnv, chunked actions, InitTracker, the policy's
primer): which state each call reads under full / reset_each_call / imported, and every refusal."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv

from recast_rl import keys
from recast_rl.envs.transforms import ChunkedActions
from recast_rl.evaluation.conditions import (
    CONDITIONS,
    FULL,
    OTHER_TASK,
    RESET_EACH_CALL,
    SIMILAR_TASK,
    StateConditionPolicy,
)
from recast_rl.policy import RecastPolicy
from tests.support.toy_env import ToyEnv

OBS = dict(action_dim=3, proprio_dim=5, task_state_dim=4)  # ToyEnv's sizes
EPISODE_LENS = (5, 9)  # chunk 4: env 0 resets after 2 calls, env 1 after 3
CALLS = 7



def _policy(memory="shared", seed=0):
    torch.manual_seed(seed)
    return RecastPolicy.from_preset("tiny", memory, **OBS).eval()


def _env(policy):
    return TransformedEnv(ToyEnv(EPISODE_LENS), Compose(ChunkedActions(), InitTracker(),
                                                        policy.make_tensordict_primer()))


def _rollout(policy, actor):
    with torch.no_grad():
        return _env(policy).rollout(CALLS, actor, break_when_any_done=False)  # [2, CALLS]


def _w0(policy):
    return policy.initial_state(1)[0]


def _imported(policy, seed=3):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict({name: torch.randn(shape, generator=gen) for name, shape in policy.memory.state_shapes().items()},
                      batch_size=[])


def _equal(a, b) -> bool:
    return set(a.keys()) == set(b.keys()) and all(torch.equal(a.get(k), b.get(k)) for k in sorted(a.keys()))


def _expected_is_init():
    """The env's own is_init per (env, call): True at each episode's first call."""
    out = torch.zeros(len(EPISODE_LENS), CALLS, dtype=torch.bool)
    for b, length in enumerate(EPISODE_LENS):
        calls = -(-length // 4)
        out[b, ::calls] = True
    return out


def test_full_carries_the_state_between_calls():
    policy = _policy()
    r = _rollout(policy, StateConditionPolicy(policy, FULL))
    w0 = _w0(policy)
    is_init = r.get(keys.IS_INIT).squeeze(-1)
    assert torch.equal(is_init, _expected_is_init())
    for b in range(2):
        for t in range(CALLS):
            read = r[b, t].get(keys.FAST_STATE)
            if is_init[b, t]:
                assert _equal(read, w0)
            else:
                assert _equal(read, r[b, t - 1].get(keys.NEXT_FAST_STATE))  # W_{t} = the previous call's write
                assert not _equal(read, w0)
    assert not _equal(r[1, 1].get(keys.FAST_STATE), w0)  # the second call reads an updated state


def test_reset_each_call_reads_w0_at_every_call_and_leaves_is_init_alone():
    policy = _policy()
    env = _env(policy)
    collector = Collector(env, StateConditionPolicy(policy, RESET_EACH_CALL), frames_per_batch=2 * CALLS,
                          total_frames=2 * CALLS)
    try:
        with torch.no_grad():
            batch = next(iter(collector))  # [2, CALLS]
    finally:
        collector.shutdown()
    assert batch.shape == (2, CALLS)
    w0 = _w0(policy)
    assert torch.equal(batch.get(keys.IS_INIT).squeeze(-1), _expected_is_init())  # the env's is_init, unchanged
    for b in range(2):
        for t in range(CALLS):
            assert _equal(batch[b, t].get(keys.FAST_STATE), w0), (b, t)
            assert not _equal(batch[b, t].get(keys.NEXT_FAST_STATE), w0)  # each call still writes


@pytest.mark.parametrize("condition", [SIMILAR_TASK, OTHER_TASK])
def test_imported_state_is_read_at_each_episode_start_then_updated(condition):
    policy = _policy()
    imported = _imported(policy)
    r = _rollout(policy, StateConditionPolicy(policy, condition, imported))
    is_init = r.get(keys.IS_INIT).squeeze(-1)
    assert torch.equal(is_init, _expected_is_init())  # the env's is_init, unchanged
    starts = 0
    for b in range(2):
        for t in range(CALLS):
            read = r[b, t].get(keys.FAST_STATE)
            if is_init[b, t]:
                starts += 1
                assert _equal(read, imported), (b, t)  # first call of every episode, incl. the second ones
            else:
                assert _equal(read, r[b, t - 1].get(keys.NEXT_FAST_STATE)), (b, t)
                assert not _equal(read, imported)
    assert starts == int(_expected_is_init().sum()) >= 4  # both envs began a second episode


@torch.no_grad()
def test_imported_state_changes_the_first_chunk():
    policy = _policy()
    obs = _env(policy).reset()

    def first_action(actor):
        policy.noise_generator = torch.Generator().manual_seed(5)
        return actor(obs.clone()).get(keys.ACTION)

    full = first_action(StateConditionPolicy(policy, FULL))
    reset = first_action(StateConditionPolicy(policy, RESET_EACH_CALL))
    imported = first_action(StateConditionPolicy(policy, SIMILAR_TASK, _imported(policy)))
    assert torch.equal(full, reset)  # at an episode start both read W_0
    assert not torch.allclose(full, imported)  # the imported state is what the policy reads


def test_state_condition_exposes_policy_keys_and_primer():
    policy = _policy()
    wrapped = StateConditionPolicy(policy, RESET_EACH_CALL)
    assert wrapped.in_keys == policy.in_keys and wrapped.out_keys == policy.out_keys
    assert wrapped.config is policy.config
    assert set(wrapped.make_tensordict_primer().primers.keys(True, True)) == set(
        policy.make_tensordict_primer().primers.keys(True, True))


def test_matched_base_runs_only_full():
    base = _policy("none")
    r = _rollout(base, StateConditionPolicy(base, FULL))
    assert r.get(keys.ACTION).shape == (2, CALLS, 4, 3)
    for condition in (RESET_EACH_CALL, SIMILAR_TASK):
        with pytest.raises(ValueError, match=rf"condition='{condition}'.*memory_kind='none'"):
            StateConditionPolicy(base, condition, _imported(_policy()) if condition == SIMILAR_TASK else None)


def test_unknown_condition_is_refused():
    with pytest.raises(ValueError, match=r"condition='partial' is unknown.*" + str(CONDITIONS).replace("(", r"\(")
                       .replace(")", r"\)")):
        StateConditionPolicy(_policy(), "partial")


@pytest.mark.parametrize(("condition", "give"), [(SIMILAR_TASK, False), (OTHER_TASK, False), (FULL, True),
                                                 (RESET_EACH_CALL, True)])
def test_imported_state_is_required_exactly_for_imported_conditions(condition, give):
    policy = _policy()
    with pytest.raises(ValueError, match=rf"condition='{condition}': imported_state is required exactly"):
        StateConditionPolicy(policy, condition, _imported(policy) if give else None)


def test_imported_state_of_wrong_shape_or_fields_is_refused():
    policy = _policy()
    good = _imported(policy)
    bad_shape = good.clone()
    bad_shape.set("w1", torch.zeros(*good.get("w1").shape[:-1], good.get("w1").shape[-1] + 1))
    missing = good.exclude("b2")
    layer_local = _imported(_policy("layer_local"))
    for bad in (bad_shape, missing, layer_local):
        with pytest.raises(ValueError, match=r"imported_state has fields/shapes .*this policy expects"):
            StateConditionPolicy(policy, OTHER_TASK, bad)
