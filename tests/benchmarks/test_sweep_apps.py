"""The sweep apps (``scripts/memory_sweep.py``, ``benchmarks/recall.py``) as Hydra multiruns: one row per grid point,
each equal to a single run of that point, and the table of the sweep's rows at the end; ``recast_rl.cli.rows``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from recast_rl.cli.rows import read_rows, row_key, run_row

ROOT = Path(__file__).resolve().parents[2]


def _app(script: str, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, str(ROOT / script), *args], cwd=cwd, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}, timeout=300)
    assert done.returncode == 0, done.stderr
    return done


def _table_lines(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if line.startswith("|")]


def _without_time(record: dict) -> dict:
    return {k: v for k, v in record.items() if k != "seconds"}


def test_a_recall_multirun_has_one_row_per_seed_equal_to_single_runs(tmp_path):
    grid = _app("benchmarks/recall.py", tmp_path, "-m", "seed=0,1", "steps=3", f"out={tmp_path / 'sweep'}")
    rows = read_rows([tmp_path / "sweep"])
    assert [(r["seed"], r["steps"]) for r in rows] == [(0, 3), (1, 3)]
    table = _table_lines(grid.stdout)
    assert len(table) == 2 + 2 and table == (tmp_path / "sweep" / "table.md").read_text().splitlines()
    single = _app("benchmarks/recall.py", tmp_path, "seed=1", "steps=3", f"out={tmp_path / 'single'}")
    (row,) = read_rows([tmp_path / "single"])
    assert row == rows[1] and _table_lines(single.stdout)[2] == table[3]  # the second job as a run of its own
    again = _app("benchmarks/recall.py", tmp_path, "-m", "seed=0,1", "steps=3", f"out={tmp_path / 'sweep'}")
    assert "row is there, skipped" in again.stdout and _table_lines(again.stdout) == table  # resumed: nothing rerun


@pytest.mark.slow
def test_a_memory_sweep_multirun_has_one_row_per_option_set_equal_to_a_single_run(tmp_path):
    args = ("preset=tiny", "steps=2", "eval_every=1", "seed=0")
    grid = _app("scripts/memory_sweep.py", tmp_path, "-m", "set=paper,none", *args, f"out={tmp_path / 'sweep'}")
    rows = read_rows([tmp_path / "sweep"])
    assert [(r["set"], r["seed"]) for r in rows] == [("paper", 0), ("none", 0)]
    table = _table_lines(grid.stdout)
    assert [line.split(" | ")[0] for line in table[2:]] == ["| paper", "| none"]
    _app("scripts/memory_sweep.py", tmp_path, "set=none", *args, f"out={tmp_path / 'single'}")
    (row,) = read_rows([tmp_path / "single"])
    assert _without_time(row) == _without_time(rows[1])  # all but the wall time
    assert (tmp_path / "sweep" / "table.md").read_text().splitlines() == table


def test_an_unknown_option_set_is_refused(tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "scripts/memory_sweep.py"), "set=no_such_set",
                           f"out={tmp_path}"], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode != 0 and "set='no_such_set' is unknown" in done.stderr
    assert not (tmp_path / "rows").exists() or not list((tmp_path / "rows").iterdir())


def test_a_row_is_computed_once_per_grid_point(tmp_path):
    cfg = OmegaConf.create({"seed": 0, "out": str(tmp_path)})
    calls = []
    first = run_row(cfg, tmp_path / "rows", lambda: calls.append(1) or {"seed": 0, "value": 1.5})
    again = run_row(cfg, tmp_path / "rows", lambda: calls.append(1) or {"seed": 0, "value": 9.0})
    assert first == again == {"seed": 0, "value": 1.5} and calls == [1]
    assert row_key(cfg) == row_key(OmegaConf.create({"seed": 0, "out": "elsewhere"}))
    assert row_key(cfg) != row_key(OmegaConf.create({"seed": 1, "out": str(tmp_path)}))


def test_rows_are_read_from_folders_and_json_lines_files(tmp_path):
    lines = tmp_path / "old.jsonl"
    lines.write_text(json.dumps({"seed": 5}) + "\n\n" + json.dumps({"seed": 6}) + "\n")
    run_row(OmegaConf.create({"seed": 7}), tmp_path / "sweep" / "rows", lambda: {"seed": 7})
    assert [r["seed"] for r in read_rows([lines, tmp_path / "sweep"])] == [5, 6, 7]
    with pytest.raises(FileNotFoundError, match="no rows at"):
        read_rows([tmp_path / "missing"])
