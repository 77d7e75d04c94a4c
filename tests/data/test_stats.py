import pytest
import torch

from recast_rl import keys
from recast_rl.data import normalization_stats


def test_stats_match_direct_computation(filled_store):
    frames = filled_store.frames()
    stats = normalization_stats(filled_store, rows_per_read=7)
    for k in (keys.PROPRIO, keys.TASK_STATE, keys.ACTION):
        x = frames[k].double()
        assert torch.allclose(stats[k, "mean"].double(), x.mean(0), atol=1e-4)
        assert torch.allclose(stats[k, "std"].double(), x.std(0, unbiased=False), atol=1e-3)
        assert torch.equal(stats[k, "min"], frames[k].amin(0)) and torch.equal(stats[k, "max"], frames[k].amax(0))
        assert int(stats[k, "count"]) == 50
    assert stats[keys.PROPRIO, "std"][2] == 0  # constant dim reported as is


def test_stats_over_an_episode_subset(filled_store):
    stats = normalization_stats(filled_store, [keys.ACTION], episodes=[1])
    assert int(stats[keys.ACTION, "count"]) == 12
    assert stats[keys.ACTION, "min"].tolist() == [100.0, -111.0]


def test_stats_reject_unknown_or_non_float_fields(filled_store):
    with pytest.raises(KeyError, match="field velocity is not in the store"):
        normalization_stats(filled_store, ["velocity"])
    with pytest.raises(KeyError, match="images/base"):
        normalization_stats(filled_store, [keys.TASK_ID])
    with pytest.raises(ValueError, match="need a float field"):
        normalization_stats(filled_store, [keys.camera_key("base")])
