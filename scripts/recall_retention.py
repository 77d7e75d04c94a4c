"""Retention of the hard recall task per seed, in the slow test's exact setting (docs/results.md).

    python scripts/recall_retention.py --out runs/retention/fast_path.jsonl     # one JSON line per run (resumable)
    python scripts/recall_retention.py --table runs/retention/fast_path.jsonl   # the Markdown table of a file

Trains what ``tests/objectives/test_recall.py`` trains, with the same library calls
(``recast_rl.benchmarks.recall``: ``recall_policy``, ``train_recall``, ``last_frame_ratio``), so the figures are
the test's: the ``fast`` flavour at ``tiny``,
T = 4, Adam 1e-3 with train.py's warmup + cosine schedule, grad-norm clip 1, the test's seeding of
data and noise, 1,500 steps per seed. Then it reports the held-out last-frame loss / cue-blind
floor with the decision frame 3 (the training window's last frame), 4, 8 and 16 frames after the
cue. ``--stable`` also continues seed 0 to the test's 3,000 steps (at the schedule's final lr) and
reports the same gaps there, the model the test's retention assertions used before (docs/results.md).

The figures depend on float-level numerics: run the script in each checkout to compare, with
``PYTHONPATH`` at that checkout (each record names the ``recast_rl`` it imported and its commit).
One thread (the test's own setting); about 3-4 minutes of one core per 1,500 steps at ``tiny``.

An argparse loop, not a Hydra multirun as ``scripts/memory_sweep.py`` is: ``--stable`` continues seed 0's
training run past 1,500 steps in the same process, so one seed gives two records from one run, which a
row per job does not hold.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import time
from functools import cache
from pathlib import Path

import torch

import recast_rl
from recast_rl.benchmarks.recall import LEARN_STEPS, STABLE_STEPS, last_frame_ratio, recall_policy, train_recall

logger = logging.getLogger("recall_retention")

GAPS = (3, 4, 8, 16)
"""Frames between the cue and the decision frame; 3 is the training window's last frame."""


@cache
def checkout() -> dict[str, str]:
    """Where the imported ``recast_rl`` lives and its commit (``+dirty``: uncommitted changes), at the first call."""
    root = Path(recast_rl.__file__).resolve().parents[1]
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return {"checkout": str(root), "commit": commit + ("+dirty" if dirty else "")}


def retention(policy: torch.nn.Module) -> dict[int, float]:
    """Last-frame loss / floor at each of ``GAPS``."""
    return {gap: last_frame_ratio(policy, gap) for gap in GAPS}


def record(seed: int, steps: int, policy: torch.nn.Module, seconds: float, label: str) -> dict:
    ratios = retention(policy)
    logger.info("%s seed %d, %d steps: %s, %d guard trips, %.0f s", label, seed, steps,
                {g: round(r, 4) for g, r in ratios.items()}, policy.memory.num_guard_resets, seconds)
    return {"label": label, "seed": seed, "steps": steps, "ratios": ratios,
            "guard_trips": policy.memory.num_guard_resets, "seconds": round(seconds, 1), **checkout()}


def runs(seed: int, stable: bool, label: str) -> list[dict]:
    """The seed's record after LEARN_STEPS, and (``stable``) after STABLE_STEPS of the same run."""
    start = time.time()
    policy = recall_policy("shared", seed)
    optimizer = train_recall(policy, seed, LEARN_STEPS)
    out = [record(seed, LEARN_STEPS, policy, time.time() - start, label)]
    if stable:
        train_recall(policy, seed, STABLE_STEPS - LEARN_STEPS, start=LEARN_STEPS, optimizer=optimizer)
        out.append(record(seed, STABLE_STEPS, policy, time.time() - start, label))
    return out


def table(paths: list[Path]) -> str:
    """Markdown: one row per (label, seed, steps), the ratios at each gap."""
    records = [json.loads(line) for path in paths for line in path.read_text().splitlines() if line.strip()]
    gaps = " | ".join(f"gap {g}" for g in GAPS)
    out = [f"| numerics | commit | seed | steps | {gaps} | guard trips | s |",
           "|---|---|---|---|" + "---|" * len(GAPS) + "---|---|"]
    for r in sorted(records, key=lambda r: (r["label"], r["steps"], r["seed"])):
        cells = " | ".join(f"{r['ratios'][str(g)]:.3f}" for g in GAPS)
        out.append(f"| {r['label']} | {r['commit']} | {r['seed']} | {r['steps']} | {cells} | {r['guard_trips']} | "
                   f"{r['seconds']:.0f} |")
    return "\n".join(out)


def done_runs(path: Path | None) -> set[tuple[str, int, int]]:
    if path is None or not path.exists():
        return set()
    return {(r["label"], r["seed"], r["steps"]) for r in map(json.loads, path.read_text().splitlines()) if r}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--stable", action="store_true", help="also continue seed 0 to the test's 3,000 steps")
    parser.add_argument("--label", default="this checkout", help="names the numerics in the table")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--table", type=Path, nargs="+", help="print the table of results files and exit")
    args = parser.parse_args()
    if args.table:
        print(table(args.table))
        return
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    torch.set_num_threads(1)
    done = done_runs(args.out)
    checkout()  # the commit as the run starts
    for seed in map(int, args.seeds.split(",")):
        stable = args.stable and seed == 0
        if (args.label, seed, STABLE_STEPS if stable else LEARN_STEPS) in done:
            continue
        for result in runs(seed, stable, args.label):
            if args.out:
                args.out.parent.mkdir(parents=True, exist_ok=True)
                with args.out.open("a") as f:
                    f.write(json.dumps(result) + "\n")
    if args.out:
        print(table([args.out]))


if __name__ == "__main__":
    main()
