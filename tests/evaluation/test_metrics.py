"""Episode records and their numbers: Wilson intervals against the closed form, a table and scipy, NCS,
pooling per (policy, condition, task) and over tasks, failure kinds."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from recast_rl.evaluation.metrics import (
    FAILURE_KINDS,
    EpisodeRecord,
    failure_kind,
    summarize,
    summarize_all,
    warn_clipped_actions,
    wilson_interval,
)

Z = 1.959963984540054  # the 97.5% normal quantile


def _wilson_reference(successes: int, n: int, z: float = Z) -> tuple[float, float]:
    """The interval's ends as the roots of (p_hat - p)^2 = z^2 p (1 - p) / n (a quadratic in p)."""
    p_hat = successes / n
    a = 1 + z * z / n
    b = -(2 * p_hat + z * z / n)
    c = p_hat * p_hat
    roots = np.roots([a, b, c]).real
    return float(roots.min()), float(roots.max())


def _record(task="T", *, policy="p", condition="full", seed=0, success=False, length=50, step_limit=50,
            failure=None, train_seed=None, first=None) -> EpisodeRecord:
    return EpisodeRecord(
        policy=policy, condition=condition, task=task, episode_seed=seed, success=success, length=length,
        step_limit=step_limit, first_success_step=(length if first is None else first) if success else None,
        failure="none" if success else (failure or "timeout"), calls=math.ceil(length / 8), instruction="go",
        train_seed=train_seed,
    )


@pytest.mark.parametrize(("successes", "n", "expected"), [
    # published values (e.g. Brown, Cai & DasGupta 2001; any Wilson table), 4 decimals
    (0, 10, (0.0, 0.2775)),
    (5, 10, (0.2366, 0.7634)),
    (10, 10, (0.7225, 1.0)),
    (17, 20, (0.6396, 0.9476)),
])
def test_wilson_interval_matches_table(successes, n, expected):
    low, high = wilson_interval(successes, n)
    assert low == pytest.approx(expected[0], abs=1e-4)
    assert high == pytest.approx(expected[1], abs=1e-4)


@pytest.mark.parametrize(("successes", "n"), [(0, 1), (1, 1), (3, 7), (1, 50), (49, 50), (250, 400)])
def test_wilson_interval_matches_closed_form(successes, n):
    low, high = wilson_interval(successes, n)
    ref_low, ref_high = _wilson_reference(successes, n)
    assert low == pytest.approx(max(ref_low, 0.0), abs=1e-9)
    assert high == pytest.approx(min(ref_high, 1.0), abs=1e-9)
    assert low <= successes / n <= high


def test_wilson_interval_narrows_with_n_and_widens_with_z():
    assert np.diff(wilson_interval(50, 100)) < np.diff(wilson_interval(5, 10))
    assert np.diff(wilson_interval(5, 10, z=2.576)) > np.diff(wilson_interval(5, 10))


def test_wilson_interval_contains_the_estimate_at_the_extremes():
    for n in range(1, 101):
        assert wilson_interval(0, n)[0] == 0.0, n
        assert wilson_interval(n, n)[1] == 1.0, n
        for successes in range(n + 1):
            low, high = wilson_interval(successes, n)
            assert low <= successes / n <= high, (successes, n)


@pytest.mark.parametrize(("successes", "n"), [(0, 0), (-1, 10), (11, 10), (1, -3)])
def test_wilson_interval_refuses_bad_counts(successes, n):
    with pytest.raises(ValueError, match=rf"successes={successes}, n={n}"):
        wilson_interval(successes, n)


def test_ncs_is_first_success_step_over_limit_and_one_for_failures():
    assert _record(success=True, length=12, step_limit=50).ncs == pytest.approx(0.24)
    assert _record(success=True, length=50, step_limit=50).ncs == pytest.approx(1.0)
    assert _record(success=False, length=20, failure="wrong_press").ncs == 1.0
    assert _record(success=False, length=50).ncs == 1.0


def test_record_dict_round_trip_carries_ncs():
    record = _record(success=True, length=12, train_seed=3)
    record.drift = [0.5, 0.25]
    data = record.to_dict()
    assert data["ncs"] == pytest.approx(0.24)
    assert EpisodeRecord.from_dict(data) == record


def test_summarize_pools_training_seeds_and_counts_failures_by_kind():
    records = [
        _record(success=True, length=10, train_seed=0, seed=0),
        _record(success=True, length=30, train_seed=1, seed=0),
        _record(success=False, length=50, failure="timeout", train_seed=0, seed=1),
        _record(success=False, length=20, failure="wrong_press", train_seed=1, seed=1),
        _record(success=False, length=40, failure="wrong_press", train_seed=2, seed=1),
    ]
    s = summarize(records, policy="p", condition="full", task="T", ceiling=0.33)
    assert (s.episodes, s.successes, s.train_seeds) == (5, 2, 3)
    assert s.success_rate == pytest.approx(0.4)
    assert (s.ci_low, s.ci_high) == pytest.approx(_wilson_reference(2, 5))
    assert s.ncs == pytest.approx((10 / 50 + 30 / 50 + 1 + 1 + 1) / 5)
    assert s.mean_length == pytest.approx((10 + 30 + 50 + 20 + 40) / 5)
    assert s.failures == {"wrong_press": 2, "timeout": 1}
    assert list(s.failures) == [k for k in FAILURE_KINDS if k in s.failures]  # FAILURE_KINDS order
    assert s.ceiling == 0.33
    assert s.to_dict()["success_rate"] == pytest.approx(0.4)


def test_summarize_without_training_seed_counts_one():
    s = summarize([_record(success=True), _record()], policy="p", condition="full", task="T")
    assert s.train_seeds == 1
    assert s.failures == {"timeout": 1}


def test_summarize_refuses_no_records():
    with pytest.raises(ValueError, match=r"policy='p'.*condition='full'.*task='T'"):
        summarize([], policy="p", condition="full", task="T")


def test_summarize_all_one_task_has_no_pooled_row():
    records = [_record("A", policy="p", success=True), _record("A", policy="q"), _record("A", policy="p")]
    out = summarize_all(records, {"A": 0.5})
    assert [(s.policy, s.condition, s.task, s.episodes) for s in out] == [("p", "full", "A", 2), ("q", "full", "A", 1)]
    assert all(s.ceiling == 0.5 for s in out)


def test_summarize_all_pools_tasks_per_policy_and_condition():
    records = [
        _record("A", success=True, seed=0), _record("A", seed=1),
        _record("B", success=True, seed=0), _record("B", success=True, seed=1), _record("B", seed=2),
        _record("A", condition="reset_each_call", seed=0),
        _record("A", policy="q", success=True, seed=0),
    ]
    out = summarize_all(records, {"A": 0.5, "B": None})
    rows = {(s.policy, s.condition, s.task): s for s in out}
    assert list(rows) == [
        ("p", "full", "A"), ("p", "full", "B"), ("p", "reset_each_call", "A"), ("q", "full", "A"),
        ("p", "full", "all"), ("p", "reset_each_call", "all"), ("q", "full", "all"),
    ]
    pooled = rows["p", "full", "all"]
    assert (pooled.episodes, pooled.successes) == (5, 3)
    assert pooled.ceiling is None  # the pooled row has no single ceiling
    assert rows["p", "full", "A"].ceiling == 0.5 and rows["p", "full", "B"].ceiling is None
    assert (rows["p", "reset_each_call", "all"].episodes, rows["q", "full", "all"].successes) == (1, 1)


def test_summarize_all_without_ceilings_leaves_them_none():
    assert summarize_all([_record("A")])[0].ceiling is None


@pytest.mark.parametrize(("success", "truncated", "flags", "expected"), [
    (True, False, {"wrong_press": True}, "none"),  # success wins over any flag
    (False, True, {}, "timeout"),
    (False, False, {}, "terminated"),
    (False, True, {"wrong_press": False, "fail": False}, "timeout"),
    (False, False, {"fail": True}, "fail"),
    (False, True, {"extra_press": True, "fail": True}, "extra_press"),
    (False, False, {"wrong_press": True, "extra_press": True, "fail": True}, "wrong_press"),
    (False, True, {"progress_ok": True}, "timeout"),  # other flags are not failure kinds
])
def test_failure_kind(success, truncated, flags, expected):
    assert failure_kind(success=success, truncated=truncated, flags=flags) == expected
    assert expected == "none" or expected in FAILURE_KINDS


@pytest.mark.parametrize("n", [1, 2, 3, 5, 10, 17, 30, 50, 100, 400, 1000])
def test_wilson_interval_matches_scipy(n):
    stats = pytest.importorskip("scipy.stats")
    for successes in sorted({0, 1, n // 3, n // 2, n - 1, n}):
        ci = stats.binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
        low, high = wilson_interval(successes, n)
        assert low == pytest.approx(ci.low, abs=1e-12), (successes, n)
        assert high == pytest.approx(ci.high, abs=1e-12), (successes, n)


def test_clipped_actions_give_one_warning_per_evaluation_with_the_count(caplog):
    records = [dataclasses.replace(_record(seed=s), clipped_actions=c) for s, c in enumerate([0, 7, 0, 5, 1])]
    with caplog.at_level(logging.WARNING, logger="recast_rl.evaluation.metrics"):
        assert warn_clipped_actions(records, "evaluation") == 3
        assert warn_clipped_actions(records[:1], "evaluation") == 0  # no clip, no warning
    assert [r.getMessage() for r in caplog.records] == [
        "evaluation: 3 of 5 episodes had actions outside the action bounds, 13 entries clipped in all "
        "(each episode's count is its record's clipped_actions)"
    ]


def test_a_record_without_a_clip_count_reads_as_none_clipped():
    data = _record().to_dict()
    del data["clipped_actions"]  # a record written before the field
    assert EpisodeRecord.from_dict(data).clipped_actions == 0
