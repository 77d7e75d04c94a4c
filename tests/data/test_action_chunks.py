import pytest
import torch

from recast_rl import keys
from recast_rl.data import DemoStore, action_chunks


def test_chunks_shift_and_pad_at_episode_end():
    actions = torch.arange(10.0).view(5, 2)  # a_t = (2t, 2t+1)
    chunk, mask = action_chunks(actions, 3)
    assert chunk.shape == (5, 3, 2) and mask.shape == (5, 3)
    for t in range(5):
        for k in range(3):
            if t + k < 5:
                assert mask[t, k]
                assert torch.equal(chunk[t, k], actions[t + k])
            else:
                assert not mask[t, k]
                assert torch.equal(chunk[t, k], torch.zeros(2))
    assert mask.sum(1).tolist() == [3, 3, 3, 2, 1]


def test_chunk_longer_than_episode():
    chunk, mask = action_chunks(torch.ones(2, 1), 4)
    assert mask.tolist() == [[True, True, False, False], [True, False, False, False]]
    assert chunk[..., 0].tolist() == [[1, 1, 0, 0], [1, 0, 0, 0]]


@pytest.mark.parametrize("bad", [torch.ones(3), torch.ones(3, 2, 1)])
def test_chunks_reject_non_2d_actions(bad):
    with pytest.raises(ValueError, match=r"expected \[T, d_a\]"):
        action_chunks(bad, 2)


def test_store_chunks_never_cross_into_the_next_episode(store_path, make_episode, schema):
    with DemoStore.create(store_path, 4, schema) as store:
        store.add_episode(make_episode(3, tag=0.0), task="t", instruction="i")
        store.add_episode(make_episode(6, tag=100.0), task="t", instruction="i")
        first = store.episode(0)
        assert first[keys.ACTION_CHUNK_MASK].tolist() == [
            [True, True, True, False],
            [True, True, False, False],
            [True, False, False, False],
        ]
        # the last frame of episode 0 must not see episode 1's actions (which are >= 100)
        assert first[keys.ACTION_CHUNK].abs().max() < 100
        second = store.episode(1)
        expected, mask = action_chunks(second[keys.ACTION], 4)
        assert torch.equal(second[keys.ACTION_CHUNK], expected)
        assert torch.equal(second[keys.ACTION_CHUNK_MASK], mask)
