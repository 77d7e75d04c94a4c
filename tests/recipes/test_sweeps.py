"""``-m`` sweeps: one output folder per job, or a refusal before anything is written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from recast_rl.cli.sweep import swept_keys

ROOT = Path(__file__).resolve().parents[2]


def _launch(recipe: str, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "recipes" / f"{recipe}.py"), *args], cwd=cwd, capture_output=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}, text=True, timeout=180)


def _train(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return _launch("train", cwd, *args)


def _written(folder: Path) -> list[str]:
    """The files under ``folder`` (Hydra's sweep record lies in multirun/DATE/TIME/)."""
    return sorted(p.name for p in folder.rglob("*") if p.is_file())


def test_the_swept_keys_of_a_command_line():
    argv = ["-m", "seed=0,1,2", "data=x", "optim.lr=range(1,3)", "--config-name", "train", "env=glob(Push*)",
            "out_dir=runs/a,b"]
    assert swept_keys(argv) == ["seed", "optim.lr", "env", "out_dir"]
    assert swept_keys(["data=x", "seed=1", "tasks={a: b}"]) == []


def test_a_sweep_that_shares_one_out_dir_is_refused_before_anything_is_written(tmp_path):
    done = _train(tmp_path, "-m", "seed=0,1", f"data={tmp_path / 'store'}", f"out_dir={tmp_path / 'run'}")
    assert done.returncode != 0
    assert (f"out_dir='{tmp_path / 'run'}' is the same folder for every job of this -m sweep over ['seed']: "
            f"interpolate the swept values, e.g. out_dir='{tmp_path / 'run'}/seed${{seed}}'") in done.stderr
    assert _written(tmp_path) == ["multirun.yaml"]  # no run dir: only Hydra's record of the sweep


def test_a_sweep_whose_out_dir_interpolates_the_seed_passes_the_check(tmp_path):
    """The jobs start (and each finds no store at data=: a StoreNotFoundError, not the sweep's refusal)."""
    done = _train(tmp_path, "-m", "seed=0,1", f"data={tmp_path / 'store'}", f"out_dir={tmp_path}/run/seed${{seed}}")
    assert done.returncode != 0 and "-m sweep" not in done.stderr
    assert "StoreNotFoundError" in done.stderr and f"no demo store at {tmp_path / 'store'}" in done.stderr
    assert _written(tmp_path) == ["multirun.yaml"]


def test_collect_demos_sweeps_check_out_dir(tmp_path):
    store, new = tmp_path / "store", tmp_path / "new"
    new.mkdir()
    done = _launch("collect_demos", new, "-m", "seed=0,1", "env=PushCube", f"out_dir={store}")
    assert done.returncode != 0
    assert f"out_dir='{store}' is the same folder for every job of this -m sweep over ['seed']" in done.stderr
    assert not store.exists() and _written(new) == ["multirun.yaml"]
