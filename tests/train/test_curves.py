"""Run history (curves.json): the success learning curves next to the losses, old files, plots."""

from __future__ import annotations

import json

import pytest

from recast_rl.train.curves import CURVES_FILE, LossHistory, plot_curves, plot_success_curves


def _history() -> LossHistory:
    return LossHistory(train=[(10, 1.0), (20, 0.5)], val=[(20, 0.6)],
                       success={"ButtonSequence-T1": [(10, 0.0), (20, 0.25)], "ButtonSequence-T3": [(20, 0.5)]})


def test_success_round_trips_and_truncates(tmp_path):
    history = _history()
    history.save(tmp_path)
    assert LossHistory.load(tmp_path) == history
    cut = history.truncate(15)
    assert cut.success == {"ButtonSequence-T1": [(10, 0.0)], "ButtonSequence-T3": []}
    assert cut.train == [(10, 1.0)] and cut.val == []


def test_a_file_without_success_loads_with_none(tmp_path):
    (tmp_path / CURVES_FILE).write_text(json.dumps({"train": [[1, 2.0]], "val": []}))
    assert LossHistory.load(tmp_path) == LossHistory(train=[(1, 2.0)])


def test_success_curves_plot_one_panel_per_task_and_refuse_none(tmp_path):
    out = plot_success_curves([("matched_base", _history()), ("oracle", LossHistory())], tmp_path / "s.png")
    assert out.stat().st_size > 5_000 and out.read_bytes()[:4] == b"\x89PNG"
    assert plot_curves([("matched_base", _history())], tmp_path / "l.png").is_file()
    with pytest.raises(ValueError, match=r"eval\.every > 0"):
        plot_success_curves([("oracle", LossHistory())], tmp_path / "none.png")
