"""The progress probe on synthetic call traces whose states encode progress linearly, or not at all."""

from __future__ import annotations

import pytest
import torch

from recast_rl.evaluation.probe import progress_probe
from recast_rl.evaluation.rollout import CallTrace

EPISODES, CALLS, S = 30, 8, 40


def _trace(make_state, progress_of, *, episodes=EPISODES, task="T", seed=0, trace=None) -> CallTrace:
    gen = torch.Generator().manual_seed(seed)
    trace = trace if trace is not None else CallTrace()
    for e in range(episodes):
        for c in range(CALLS):
            p = progress_of(e, c, gen)
            trace.states.append(make_state(p, gen))
            trace.progress.append(p)
            trace.call.append(c)
            trace.episode.append(e)
            trace.task.append(task)
    return trace


def _random_progress(e, c, gen):
    return int(torch.randint(0, 4, (), generator=gen))  # independent of the call index


DIRECTION = torch.randn(S, generator=torch.Generator().manual_seed(99))


def _linear_state(p, gen):
    return p * DIRECTION + 0.05 * torch.randn(S, generator=gen)


def _noise_state(p, gen):
    return torch.randn(S, generator=gen)


def test_states_that_encode_progress_are_read_back():
    result = progress_probe(_trace(_linear_state, _random_progress))
    assert result.accuracy_state >= 0.95
    assert result.accuracy_call_index < 0.6  # progress is independent of the call index here
    assert result.accuracy_majority < 0.6
    assert result.calls_train + result.calls_test == EPISODES * CALLS
    assert result.calls_test % CALLS == 0  # whole episodes on each side
    assert result.calls_test == CALLS * round(0.3 * EPISODES)


def test_noise_states_score_near_the_majority_baseline():
    result = progress_probe(_trace(_noise_state, _random_progress))
    assert result.accuracy_state < 0.6  # 4 equally likely counts: chance is 0.25
    assert abs(result.accuracy_state - result.accuracy_majority) < 0.25


def test_call_index_reference_predicts_progress_that_follows_time():
    result = progress_probe(_trace(_noise_state, lambda e, c, gen: c // 2))
    assert result.accuracy_call_index == pytest.approx(1.0)
    assert result.accuracy_state < 0.6


def test_calls_without_progress_are_left_out():
    trace = _trace(_linear_state, _random_progress)
    _trace(_noise_state, lambda e, c, gen: -1, episodes=5, task="PushCube", trace=trace)
    result = progress_probe(trace)
    assert result.calls_train + result.calls_test == EPISODES * CALLS
    assert result.accuracy_state >= 0.95


def test_probe_is_deterministic_per_seed_and_splits_by_seed():
    trace = _trace(_noise_state, _random_progress)
    assert progress_probe(trace, seed=3) == progress_probe(trace, seed=3)
    splits = {progress_probe(trace, seed=s).accuracy_majority for s in range(6)}
    assert len(splits) > 1  # another seed, another split
    assert progress_probe(trace, test_fraction=0.5).calls_test == CALLS * 15
    d = progress_probe(trace).to_dict()
    assert set(d) == {"calls_train", "calls_test", "accuracy_state", "accuracy_call_index", "accuracy_majority"}


def test_probe_refuses_traces_without_progress_or_with_one_episode():
    with pytest.raises(ValueError, match="no calls with a task progress"):
        progress_probe(_trace(_noise_state, lambda e, c, gen: -1, episodes=3))
    with pytest.raises(ValueError, match=r"at least 2 episodes.*has 1"):
        progress_probe(_trace(_linear_state, _random_progress, episodes=1))
    with pytest.raises(ValueError, match="no calls with a task progress"):
        progress_probe(CallTrace())


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.2, 1.5])
def test_probe_refuses_bad_test_fraction(fraction):
    with pytest.raises(ValueError, match=f"test_fraction={fraction}"):
        progress_probe(_trace(_linear_state, _random_progress), test_fraction=fraction)
