"""The training recipe's memory schedules: window curriculum and inner-lr warmup."""

import pytest

from recast_rl.train.schedules import InnerLrWarmup, WindowSchedule


def test_window_schedule_switches_after_each_first_step():
    schedule = WindowSchedule.parse([[0, 2], [300, 4], [600, 8]], final_window=8)
    assert [schedule.window_at(s) for s in (1, 300, 301, 600, 601, 5000)] == [2, 2, 4, 4, 8, 8]
    assert schedule.windows == (2, 4, 8)
    assert WindowSchedule.parse(None, final_window=16).window_at(1) == 16


@pytest.mark.parametrize("value", [[], [[10, 2]], [[0, 2], [0, 4]], [[0, 9]], [[0, 0]], [[0, 2, 3]], "2,4",
                                   [[0, 2.5]], [[0, True]]])
def test_window_schedule_refuses_bad_stages(value):
    with pytest.raises(ValueError, match=r"window_schedule=.*recipe\.window=8"):
        WindowSchedule.parse(value, final_window=8)


def test_inner_lr_warmup_ramps_to_one():
    warmup = InnerLrWarmup(steps=100, start=0.2)
    assert warmup.scale_at(0) == pytest.approx(0.2)
    assert warmup.scale_at(50) == pytest.approx(0.6)
    assert warmup.scale_at(100) == 1.0 and warmup.scale_at(1000) == 1.0
    assert InnerLrWarmup().scale_at(1) == 1.0


@pytest.mark.parametrize(("steps", "start", "field"), [(-1, 0.1, "inner_lr_warmup_steps"),
                                                       (10, 0.0, "inner_lr_warmup_start"),
                                                       (10, 1.5, "inner_lr_warmup_start")])
def test_inner_lr_warmup_refuses_bad_values(steps, start, field):
    with pytest.raises(ValueError, match=f"memory_schedule.{field}="):
        InnerLrWarmup(steps, start)
