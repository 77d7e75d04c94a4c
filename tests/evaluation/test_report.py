"""Evaluation outputs on hand-built records: exact Markdown tables, the observation-leak check, the PNG
plots and the results folder written by write_results."""

from __future__ import annotations

import json
import logging

import pytest

from recast_rl.envs.config import load_env_config
from recast_rl.envs.tasks.config_ceiling import memoryless_ceiling_for
from recast_rl.evaluation.metrics import EpisodeRecord, Summary, summarize_all
from recast_rl.evaluation.probe import ProbeResult
from recast_rl.evaluation.report import (
    conditions_table,
    details_table,
    observation_leak_warnings,
    plot_drift,
    plot_success,
    results_table,
    success_cell,
    task_programs,
)
from recast_rl.evaluation.suite import write_results

T1, PUSH = "ButtonSequence-T1", "PushCube"
T1_TEXT = "press orange once, then blue twice"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _records(policy, task, *, successes, failures, condition="full", success_length=32, step_limit=160,
             instruction=T1_TEXT, drift=True):
    """``successes`` episodes that succeed at ``success_length``, then one per ``(kind, length)`` of ``failures``."""
    out = []
    rows = [("none", success_length)] * successes + list(failures)
    for seed, (kind, length) in enumerate(rows):
        success = kind == "none"
        calls = -(-length // 8)
        out.append(EpisodeRecord(
            policy=policy, condition=condition, task=task, episode_seed=seed, success=success, length=length,
            step_limit=step_limit, first_success_step=length if success else None, failure=kind, calls=calls,
            instruction=instruction, drift=[0.1 * (k + 1) for k in range(calls)] if drift else [],
        ))
    return out


def _suite_records(push=(10, 0)):
    """recast: T1 17/20 (2 wrong presses, 1 timeout), PushCube push[0]/10; base (memoryless): T1 5/20,
    PushCube push[1]/10."""
    return (
        _records("recast", T1, successes=17, failures=[("wrong_press", 30), ("wrong_press", 30), ("timeout", 160)])
        + _records("base", T1, successes=5, failures=[("timeout", 160)] * 15, drift=False)
        + _records("recast", PUSH, successes=push[0], failures=[("timeout", 50)] * (10 - push[0]),
                   success_length=20, step_limit=50, instruction="push the cube to the goal")
        + _records("base", PUSH, successes=push[1], failures=[("timeout", 50)] * (10 - push[1]), step_limit=50,
                   drift=False, instruction="push the cube onto the target")
    )


def _summary(policy="base", task=T1, *, ci_low, ceiling, successes=5, episodes=20, condition="full"):
    return Summary(policy=policy, condition=condition, task=task, episodes=episodes, successes=successes,
                   ci_low=ci_low, ci_high=0.5, ncs=1.0, mean_length=100.0, failures={}, ceiling=ceiling)


def test_success_cell_rounds_rate_and_interval():
    records = _records("recast", T1, successes=17, failures=[("timeout", 160)] * 3)
    (s,) = summarize_all(records)
    assert success_cell(s) == "85 [64, 95]"


def test_results_table_exact_markdown():
    records = _suite_records()
    summaries = summarize_all(records, {T1: 1 / 3, PUSH: None})
    assert results_table(summaries, records) == "\n".join([
        "| task | program | memoryless ceiling | recast | base |",
        "|---|---|---|---|---|",
        f"| {T1} | {T1_TEXT} | 33 | 85 [64, 95] | 25 [11, 47] |",
        f"| {PUSH} | - | - | 100 [72, 100] | 0 [0, 28] |",
        "| all | all tasks pooled | - | 90 [74, 97] | 17 [7, 34] |",
        "",
        "Success % [Wilson 95% interval] over 10, 20 episodes per task (condition: full).",
    ])


def test_results_table_filters_the_condition_and_marks_missing_cells():
    records = _suite_records() + _records("recast", T1, successes=1, failures=[("timeout", 160)],
                                          condition="reset_each_call")
    summaries = summarize_all(records, {T1: 1 / 3})
    table = results_table(summaries, records, condition="reset_each_call").splitlines()
    assert table[0] == "| task | program | memoryless ceiling | recast |"
    assert table[2] == f"| {T1} | {T1_TEXT} | 33 | 50 [9, 91] |"
    assert table[3] == "| all | all tasks pooled | - | 50 [9, 91] |"  # pooled: other conditions have 2 tasks
    assert table[-1].endswith("over 2 episodes per task (condition: reset_each_call).")
    only_recast = [s for s in summaries if not (s.policy == "base" and s.task == PUSH)]
    full = results_table(only_recast, records).splitlines()
    assert full[3] == f"| {PUSH} | - | - | 100 [72, 100] | - |"


def test_task_programs_names_sampled_programs():
    records = (_records("p", T1, successes=1, failures=[]) +
               _records("p", "ButtonSequence", successes=1, failures=[], instruction="press red twice") +
               _records("p", "ButtonSequence", successes=1, failures=[], instruction="press blue once") +
               _records("p", "ButtonSequence", successes=1, failures=[], instruction="press red twice"))
    assert task_programs(records) == {T1: T1_TEXT, "ButtonSequence": "sampled (2 programs)"}


def test_details_table_exact_rows():
    records = _suite_records()
    summaries = summarize_all(records, {T1: 1 / 3})
    lines = details_table(summaries).splitlines()
    assert lines[0] == "| policy | condition | task | episodes | success % | 95% CI | NCS | mean length | failures |"
    assert lines[1] == "|---|---|---|---|---|---|---|---|---|"
    # recast on T1: 17 successes at step 32 of 160 (NCS 0.2), 2 wrong presses at 30, one timeout at 160
    assert lines[2] == f"| recast | full | {T1} | 20 | 85 | [64, 95] | 0.320 | 38.2 | wrong_press 2, timeout 1 |"
    assert lines[3] == f"| base | full | {T1} | 20 | 25 | [11, 47] | 0.800 | 128.0 | timeout 15 |"
    assert lines[4] == f"| recast | full | {PUSH} | 10 | 100 | [72, 100] | 0.400 | 20.0 | - |"
    assert len(lines) == 2 + 6  # 4 (policy, task) rows + 2 pooled rows


def test_conditions_table_names_sources_and_missing_conditions():
    records = (_records("recast", T1, successes=17, failures=[("timeout", 160)] * 3)
               + _records("recast", T1, successes=5, failures=[("timeout", 160)] * 15, condition="reset_each_call")
               + _records("recast", T1, successes=10, failures=[("timeout", 160)] * 10, condition="similar_task")
               + _records("recast", "ButtonSequence-T2", successes=0, failures=[("timeout", 160)] * 10)
               + _records("base", T1, successes=1, failures=[("timeout", 160)]))
    summaries = summarize_all(records)
    table = conditions_table(summaries, policy="recast", sources={(T1, "similar_task"): "ButtonSequence-T2"})
    assert table == "\n".join([
        "| task | full | reset_each_call | similar_task |",
        "|---|---|---|---|",
        f"| {T1} | 85 [64, 95] | 25 [11, 47] | 50 [30, 70] (from ButtonSequence-T2) |",
        "| ButtonSequence-T2 | 0 [0, 28] | n/a | n/a |",
    ])


def test_observation_leak_warning_fires_exactly_above_the_ceiling(caplog):
    summaries = [
        _summary("base", T1, ci_low=0.12, ceiling=0.10),  # leaks
        _summary("base", "ButtonSequence-T2", ci_low=0.10, ceiling=0.10),  # at the ceiling: no
        _summary("base", "ButtonSequence-T3", ci_low=0.05, ceiling=0.10),  # below: no
        _summary("base", PUSH, ci_low=0.9, ceiling=None),  # no memory task: no
        _summary("recast", T1, ci_low=0.6, ceiling=0.10),  # has memory: no
    ]
    with caplog.at_level(logging.WARNING, logger="recast_rl.evaluation.report"):
        warnings = observation_leak_warnings(summaries, memoryless=["base"])
    assert len(warnings) == 1
    assert warnings[0].startswith(f"base on {T1}: success 25 [12, 50] exceeds the memoryless ceiling 10")
    assert [r.getMessage() for r in caplog.records] == warnings
    assert observation_leak_warnings(summaries, memoryless=[]) == []


def _assert_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 5_000


def test_plot_success_and_drift_write_pngs(tmp_path):
    records = _suite_records(push=(9, 1))  # no 0% / 100% row: see test_plot_success_with_a_perfect_task
    summaries = summarize_all(records, {T1: 1 / 3})
    assert plot_success(summaries, tmp_path / "plots" / "success.png") == tmp_path / "plots" / "success.png"
    _assert_png(tmp_path / "plots" / "success.png")
    assert plot_drift(records, tmp_path / "drift.png") == tmp_path / "drift.png"
    _assert_png(tmp_path / "drift.png")


def test_plot_success_with_a_perfect_task(tmp_path):
    summaries = summarize_all(_suite_records(push=(10, 0)), {T1: 1 / 3})
    _assert_png(plot_success(summaries, tmp_path / "success.png"))


def test_write_results_plots_full_vs_reset_for_the_policies_with_both(tmp_path, monkeypatch):
    """With full and reset_each_call in the records, full_vs_reset.png has one bar series per (policy,
    condition) of the policies that ran both: base (memoryless) ran full only and is left out."""
    from matplotlib.axes import Axes

    records = _suite_records(push=(9, 1)) + _records("recast", T1, successes=2, failures=[("timeout", 160)] * 18,
                                                     condition="reset_each_call")
    labels, bar = [], Axes.bar
    monkeypatch.setattr(Axes, "bar", lambda self, *a, **kw: labels.append(kw["label"]) or bar(self, *a, **kw))
    out = tmp_path / "suite"
    write_results(out, records, {T1: load_env_config(T1), PUSH: load_env_config(PUSH)}, memoryless=["base"],
                  title="Suite", command="run it")
    assert labels == ["recast", "base",  # success.png: full
                      "recast (full)", "recast (reset_each_call)"]  # full_vs_reset.png
    _assert_png(out / "full_vs_reset.png")


def test_plot_drift_without_states_writes_nothing(tmp_path):
    records = _records("base", T1, successes=1, failures=[], drift=False)
    assert plot_drift(records, tmp_path / "drift.png") is None
    assert not (tmp_path / "drift.png").exists()


def test_write_results_folder(tmp_path, caplog):
    records = _suite_records(push=(9, 1))  # no 100% row (test_plot_success_with_a_perfect_task)
    tasks = {T1: load_env_config(T1), PUSH: load_env_config(PUSH)}
    ceiling = memoryless_ceiling_for(tasks[T1])
    assert 0 < ceiling < 0.11  # base's 5/20 has ci_low 0.11: above it, so the leak check fires
    probes = {"recast": ProbeResult(calls_train=70, calls_test=30, accuracy_state=0.9, accuracy_call_index=0.5,
                                    accuracy_majority=0.4)}
    out = tmp_path / "results" / "suite"
    with caplog.at_level(logging.WARNING):
        text, summaries = write_results(out, records, tasks, memoryless=["base"], title="Suite", command="run it",
                                        probes=probes)
    assert sorted(p.name for p in out.iterdir()) == ["drift.png", "episodes.json", "results.md", "success.png",
                                                     "summary.json"]
    assert (out / "results.md").read_text() == text + "\n"
    assert text.startswith("# Suite\n\nCommand: `run it`\n")
    assert results_table(summaries, records) in text
    assert f"| {T1} | {T1_TEXT} | 10 | 85 [64, 95] | 25 [11, 47] |" in text  # the config's own ceiling
    assert details_table(summaries) in text
    assert "## Warnings" in text and f"- base on {T1}: success 25 [11, 47]" in text
    assert "| recast | 70 / 30 | 0.900 | 0.500 | 0.400 |" in text

    episodes = json.loads((out / "episodes.json").read_text())
    assert [EpisodeRecord.from_dict(e) for e in episodes] == records
    assert episodes[0]["ncs"] == pytest.approx(32 / 160)
    summary = json.loads((out / "summary.json").read_text())
    assert [s["task"] for s in summary["summaries"]] == [s.task for s in summaries]
    assert summary["summaries"][0]["success_rate"] == pytest.approx(0.85)
    assert summary["probes"]["recast"]["calls_test"] == 30
    assert len(summary["warnings"]) == 1 and summary["warnings"][0].startswith(f"base on {T1}")
    _assert_png(out / "success.png")
    _assert_png(out / "drift.png")
