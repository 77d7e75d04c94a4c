"""Evaluation outputs: the Markdown results table, per-episode JSON, a success bar chart with Wilson
intervals, the ‖W_t - W_0‖ plot, and the observation-leak check of the memoryless control."""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

from recast_rl.core.atomic import write_text_atomic
from recast_rl.evaluation.metrics import EpisodeRecord, Summary

logger = logging.getLogger(__name__)


def _pct(x: float) -> str:
    return f"{100 * x:.0f}"


def success_cell(s: Summary) -> str:
    """``"85 [72, 93]"``: success % with its Wilson 95% interval."""
    return f"{_pct(s.success_rate)} [{_pct(s.ci_low)}, {_pct(s.ci_high)}]"


def task_programs(records: Sequence[EpisodeRecord]) -> dict[str, str]:
    """The program column of a memory task: the instruction when its episodes share one, else
    ``sampled (k programs)``."""
    texts: dict[str, set[str]] = {}
    for r in records:
        texts.setdefault(r.task, set()).add(r.instruction)
    return {t: next(iter(v)) if len(v) == 1 else f"sampled ({len(v)} programs)" for t, v in texts.items()}


def results_table(summaries: Sequence[Summary], records: Sequence[EpisodeRecord], *, condition: str = "full") -> str:
    """Rows = tasks (then ``all``), columns = policies: success % [Wilson 95%] under ``condition``."""
    rows = [s for s in summaries if s.condition == condition]
    policies = list(dict.fromkeys(s.policy for s in rows))
    tasks = list(dict.fromkeys(s.task for s in rows))
    cell = {(s.task, s.policy): s for s in rows}
    programs = task_programs(records)
    lines = ["| task | program | memoryless ceiling | " + " | ".join(policies) + " |",
             "|---|---|---|" + "---|" * len(policies)]
    for task in tasks:
        first = next(s for s in rows if s.task == task)
        ceiling = "-" if first.ceiling is None else _pct(first.ceiling)
        program = "all tasks pooled" if task == "all" else programs[task] if first.ceiling is not None else "-"
        cells = [success_cell(cell[task, p]) if (task, p) in cell else "-" for p in policies]
        lines.append(f"| {task} | {program} | {ceiling} | " + " | ".join(cells) + " |")
    episodes = {s.episodes for s in rows if s.task != "all"}
    lines.append("")
    lines.append(f"Success % [Wilson 95% interval] over {', '.join(map(str, sorted(episodes)))} episodes per task "
                 f"(condition: {condition}).")
    return "\n".join(lines)


def conditions_table(summaries: Sequence[Summary], *, policy: str, sources: dict[tuple[str, str], str]) -> str:
    """Rows = tasks, columns = state conditions of one policy: success % [Wilson 95%]; ``sources``
    ``{(task, condition): source task}`` names the imported state's task under the cell."""
    rows = [s for s in summaries if s.policy == policy and s.task != "all"]
    conditions = list(dict.fromkeys(s.condition for s in rows))
    tasks = list(dict.fromkeys(s.task for s in rows))
    cell = {(s.task, s.condition): s for s in rows}
    lines = ["| task | " + " | ".join(conditions) + " |", "|---|" + "---|" * len(conditions)]
    for task in tasks:
        cells = []
        for c in conditions:
            if (task, c) not in cell:
                cells.append("n/a")
                continue
            source = sources.get((task, c))
            cells.append(success_cell(cell[task, c]) + (f" (from {source})" if source else ""))
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def details_table(summaries: Sequence[Summary]) -> str:
    """Every summary: episodes, success, interval, NCS, mean length, failure kinds."""
    lines = ["| policy | condition | task | episodes | success % | 95% CI | NCS | mean length | failures |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        failures = ", ".join(f"{k} {v}" for k, v in s.failures.items()) or "-"
        lines.append(f"| {s.policy} | {s.condition} | {s.task} | {s.episodes} | {_pct(s.success_rate)} | "
                     f"[{_pct(s.ci_low)}, {_pct(s.ci_high)}] | {s.ncs:.3f} | {s.mean_length:.1f} | {failures} |")
    return "\n".join(lines)


def observation_leak_warnings(summaries: Sequence[Summary], memoryless: Sequence[str]) -> list[str]:
    """A warning for each memoryless policy (``memoryless`` labels) whose success interval lies wholly
    above its task's memoryless ceiling: it solves more than the observation allows, so the observation
    leaks progress (or the ceiling's model is wrong)."""
    warnings = []
    for s in summaries:
        if s.policy in memoryless and s.ceiling is not None and s.ci_low > s.ceiling:
            warnings.append(f"{s.policy} on {s.task}: success {success_cell(s)} exceeds the memoryless ceiling "
                            f"{_pct(s.ceiling)} by more than its interval: check the observation for a leak")
    for w in warnings:
        logger.warning(w)
    return warnings


def write_json(path: Path, payload: object) -> Path:
    write_text_atomic(path, json.dumps(payload, indent=1) + "\n")
    return path


def plot_success(summaries: Sequence[Summary], path: Path, *, condition: str = "full",
                 conditions: Sequence[str] | None = None) -> Path:
    """Grouped bars: success per task per policy, Wilson 95% error bars, the ceiling as a dashed line.

    ``conditions``: several conditions side by side (bars "policy (condition)"), for the policies that
    have all of them, e.g. ``["full", "reset_each_call"]``; default: ``condition`` alone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    wanted = list(conditions or [condition])
    have = {(s.policy, s.condition) for s in summaries}
    complete = {p for p, _ in have if all((p, c) in have for c in wanted)}
    rows = [s for s in summaries if s.condition in wanted and s.policy in complete]
    series = [(p, c) for p in dict.fromkeys(s.policy for s in rows) for c in wanted]  # every pair exists
    tasks = list(dict.fromkeys(s.task for s in rows))
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(tasks) * max(1, len(series)) / 2), 3.8))
    for i, (policy, cond) in enumerate(series):
        xs, ys, lo, hi = [], [], [], []
        for j, task in enumerate(tasks):
            s = next((s for s in rows if s.task == task and s.policy == policy and s.condition == cond), None)
            if s is None:
                continue
            xs.append(j + (i - (len(series) - 1) / 2) * width)
            ys.append(100 * s.success_rate)
            lo.append(100 * (s.success_rate - s.ci_low))
            hi.append(100 * (s.ci_high - s.success_rate))
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=3, label=policy if len(wanted) == 1 else f"{policy} ({cond})")
    for j, task in enumerate(tasks):
        ceiling = next((s.ceiling for s in rows if s.task == task and s.ceiling is not None), None)
        if ceiling is not None:
            ax.hlines(100 * ceiling, j - 0.45, j + 0.45, colors="black", linestyles="--", linewidth=1)
    ax.set_xticks(range(len(tasks)), tasks, rotation=20, ha="right")
    ax.set_ylabel("success % (95% Wilson)")
    ax.set_ylim(0, 105)
    ax.set_title(f"success per task ({' vs '.join(wanted)}); dashed: memoryless ceiling", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_drift(records: Sequence[EpisodeRecord], path: Path) -> Path | None:
    """Mean ‖W_{t+1} - W_0‖ after each policy call, one line per (policy, condition, task) with a state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[tuple[str, str, str], list[list[float]]] = {}
    for r in records:
        if r.drift:
            groups.setdefault((r.policy, r.condition, r.task), []).append(r.drift)
    if not groups:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    for (policy, condition, task), drifts in groups.items():
        longest = max(len(d) for d in drifts)
        mean = [sum(d[t] for d in drifts if len(d) > t) / sum(len(d) > t for d in drifts) for t in range(longest)]
        label = f"{policy} / {task}" + ("" if condition == "full" else f" / {condition}")
        ax.plot(range(1, longest + 1), mean, label=label, linewidth=1)
    ax.set_xlabel("policy call")
    ax.set_ylabel("mean ‖W_t - W_0‖ (after the call)")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
