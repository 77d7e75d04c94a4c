"""`make demo`'s smoke run: a real env, a Collector and the fast state moving from W_0."""

import runpy
import sys

import pytest


@pytest.mark.parametrize("memory", ["shared", "none"])
def test_policy_smoke_run_prints_the_state_moving(memory, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["policy_smoke.py", "--calls", "3", "--memory", memory])
    runpy.run_path("recipes/policy_smoke.py", run_name="__main__")
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.strip()[:1].isdigit()]
    assert [r[1] for r in rows[:3]] == ["True", "False", "False"]
    assert [int(r[2]) for r in rows[:3]] == [8, 16, 24]  # env steps: one chunk of H=8 per call
    if memory == "shared":
        drift_in = [float(r[3]) for r in rows[:3]]
        drift_out = [float(r[4]) for r in rows[:3]]
        assert drift_in[0] == 0.0 and drift_in[1:] == drift_out[:2]  # each call reads the last update
        assert drift_out[0] > 0 and drift_out[2] > drift_out[1] > drift_out[0]
    else:
        assert all(r[3] == r[4] == "-" for r in rows[:3])
