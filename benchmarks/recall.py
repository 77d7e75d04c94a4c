"""The hard recall task (``recast_rl.benchmarks.recall``): per seed, the last-frame loss / cue-blind floor
after training, and its retention 4, 8 and 16 frames past the window.

    python benchmarks/recall.py --preset tiny --flavour fast --seeds 0,1,2
    python benchmarks/recall.py --memory none --seeds 0          # Matched Base, the control (stays >= 1)
    python benchmarks/recall.py --seeds 0,1,2 --out runs/recall/tiny_fast.jsonl   # one JSON line per seed

One thread; about 2-4 minutes of one core per seed at ``tiny``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path

from recast_rl.benchmarks.recall import FLAVOUR, LEARN_STEPS, PRESET, RETENTION_GAPS, RecallResult, run_recall
from recast_rl.config import MEMORY_FLAVOURS


def table(results: list[RecallResult]) -> str:
    """Markdown: one row per seed."""
    gaps = " | ".join(f"gap {g}" for g in RETENTION_GAPS)
    lines = [f"| memory | seed | steps | last frame / floor | {gaps} | guard trips |",
             "|---|---|---|---|" + "---|" * len(RETENTION_GAPS) + "---|"]
    for r in results:
        cells = " | ".join(f"{r.retention[g]:.3f}" for g in RETENTION_GAPS)
        lines.append(f"| {r.memory} | {r.seed} | {r.steps} | {r.ratio:.3f} | {cells} | {r.guard_trips} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default=PRESET, help="the policy preset (widths)")
    parser.add_argument("--flavour", default=FLAVOUR, choices=sorted(MEMORY_FLAVOURS), help="the memory flavour")
    parser.add_argument("--memory", default="shared", help="the memory kind (none: Matched Base)")
    parser.add_argument("--seeds", default="0,1,2", help="comma list of seeds")
    parser.add_argument("--steps", type=int, default=LEARN_STEPS, help="Adam steps per seed")
    parser.add_argument("--out", type=Path, help="append one JSON line per seed here")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    try:
        seeds = tuple(int(s) for s in args.seeds.split(","))
    except ValueError:
        parser.error(f"--seeds={args.seeds!r} is invalid: expected a comma list of ints, e.g. 0,1,2")
    results = run_recall(seeds, memory=args.memory, preset=args.preset, flavour=args.flavour, steps=args.steps)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with args.out.open("a") as f:
            for r in results:
                f.write(json.dumps({**dataclasses.asdict(r), "preset": args.preset, "flavour": args.flavour}) + "\n")
    print(table(results))


if __name__ == "__main__":
    main()
