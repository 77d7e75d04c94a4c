"""One table from the evaluations of ``scripts/motor_skill_run.sh`` runs (docs/results.md).

    python scripts/motor_skill_table.py runs/exp12/oracle_w64 runs/exp12/mb_w64 ...

Per run and condition (from the run's config.yaml and eval/summary.json): the memory kind, the
preset, the store, steps x windows, success % [Wilson 95 %] per task, pooled success and the
failure counts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml


def percent(successes: int, low: float, high: float, episodes: int) -> str:
    return f"{100 * successes / episodes:.0f} [{100 * low:.0f}, {100 * high:.0f}]"


def rows(run: Path) -> list[str]:
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    overrides = cfg.get("policy_overrides") or {}
    preset = cfg["policy"] + (f" + {overrides}" if overrides else "")
    summaries = json.loads((run / "eval" / "summary.json").read_text())["summaries"]
    out = []
    for condition in dict.fromkeys(s["condition"] for s in summaries):
        cells, failures, successes, episodes = [], {}, 0, 0
        for s in (s for s in summaries if s["condition"] == condition and s["task"] != "all"):  # "all": pooled
            cells.append(percent(s["successes"], s["ci_low"], s["ci_high"], s["episodes"]))
            successes, episodes = successes + s["successes"], episodes + s["episodes"]
            for kind, count in s["failures"].items():
                failures[kind] = failures.get(kind, 0) + count
        failed = ", ".join(f"{k} {v}" for k, v in sorted(failures.items()))
        out.append(f"| {run.name} | {cfg['memory']} | {preset} | {Path(cfg['data']).name} | "
                   f"{cfg['steps']} x {cfg['batch_size']} | {condition} | {' | '.join(cells)} | "
                   f"{100 * successes / episodes:.0f} | {failed} |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    print("| run | memory | preset | store | steps x windows | condition | T1 | T2 | T3 | pooled | failures |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        for row in rows(run):
            print(row)


if __name__ == "__main__":
    main()
