"""The hard recall task (``recast_rl.benchmarks.recall``): per seed, the last-frame loss / cue-blind floor
after training, and its retention 4, 8 and 16 frames past the window.

    python benchmarks/recall.py -m seed=0,1,2 preset=tiny flavour=fast
    python benchmarks/recall.py memory=none seed=0 out=runs/recall/base   # Matched Base, the control (stays >= 1)
    python benchmarks/recall.py --table runs/recall                       # the Markdown table of a folder's rows

A Hydra app (``benchmarks/configs/recall.yaml``): each job trains one seed and writes its row atomically to
``out/rows`` (``recast_rl.cli.rows``; a rerun skips the seeds that have one); at the end of the run or sweep
the table of every row in ``out`` is printed and written to ``out/table.md``. One thread; about 2-4 minutes
of one core per seed at ``tiny``.
"""

from __future__ import annotations

import dataclasses
import sys

import hydra
from omegaconf import DictConfig

from recast_rl.benchmarks.recall import RETENTION_GAPS, run_recall
from recast_rl.cli.rows import TableCallback, read_rows, run_row
from recast_rl.config import MEMORY_FLAVOURS


def table(records: list[dict]) -> str:
    """Markdown: one row per seed, in the order the rows were written."""
    gaps = " | ".join(f"gap {g}" for g in RETENTION_GAPS)
    lines = [f"| memory | seed | steps | last frame / floor | {gaps} | guard trips |",
             "|---|---|---|---|" + "---|" * len(RETENTION_GAPS) + "---|"]
    for r in records:
        cells = " | ".join(f"{r['retention'][str(g)]:.3f}" for g in RETENTION_GAPS)
        lines.append(f"| {r['memory']} | {r['seed']} | {r['steps']} | {r['ratio']:.3f} | {cells} "
                     f"| {r['guard_trips']} |")
    return "\n".join(lines)


class PrintTable(TableCallback):
    """The sweep's table on stdout, as ``--table`` prints it."""

    def emit(self, text: str) -> None:
        print(text)


@hydra.main(config_path="configs", config_name="recall", version_base=None)
def main(cfg: DictConfig) -> None:
    """One seed: its row in ``cfg.out``/rows, unless it is there."""
    if cfg.flavour not in MEMORY_FLAVOURS:
        raise ValueError(f"flavour={cfg.flavour!r} is unknown: expected one of {sorted(MEMORY_FLAVOURS)}")

    def compute() -> dict:
        (result,) = run_recall((cfg.seed,), memory=cfg.memory, preset=cfg.preset, flavour=cfg.flavour,
                               steps=cfg.steps)
        return {**dataclasses.asdict(result), "preset": cfg.preset, "flavour": cfg.flavour}

    run_row(cfg, f"{cfg.out}/rows", compute)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--table"]:  # the table of sweep folders or JSON-lines files, no run
        print(table(read_rows(sys.argv[2:])))
    else:
        main()
