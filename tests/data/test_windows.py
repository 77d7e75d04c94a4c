import pytest
import torch

from recast_rl import keys
from recast_rl.data import DemoStore, EpisodeWindowSampler

LENGTHS = (5, 12, 3, 30)  # the filled_store fixture's episodes


def _check_windows(sample, window, stride, lengths=LENGTHS, *, strict=True):
    ep = sample[keys.EPISODE]  # [B, T]
    frame = sample[keys.FRAME_INDEX]  # [B, T]
    mask = sample[keys.WINDOW_MASK]  # [B, T]
    assert ep.shape == frame.shape == mask.shape == (sample.batch_size[0], window)
    assert (ep == ep[:, :1]).all(), "a window crossed an episode boundary"
    length = torch.tensor(lengths)[ep[:, 0]].unsqueeze(1)  # [B, 1]
    expected = frame[:, :1] + torch.arange(window) * stride
    assert torch.equal(mask, expected < length)
    assert torch.equal(frame[mask], expected[mask]), "window frames are not stride apart"
    assert (frame < length).all()
    if strict:
        assert mask.all()
    # the stored data follows the frame index: proprio[..., 0] = 100 * episode + frame
    assert torch.equal(sample[keys.PROPRIO][..., 0], (100 * ep + frame).float())


@pytest.mark.parametrize(("window", "stride"), [(4, 1), (3, 2), (2, 8), (1, 1)])
def test_windows_stay_in_one_episode_with_the_right_stride(filled_store, window, stride):
    rb = filled_store.window_sampler(window, 64, stride=stride, generator=torch.Generator().manual_seed(0))
    for _ in range(5):
        sample = rb.sample()
        assert sample.batch_size == (64, window)
        _check_windows(sample, window, stride)
        span = (window - 1) * stride + 1
        assert set(sample[keys.EPISODE][:, 0].tolist()) <= {i for i, n in enumerate(LENGTHS) if n >= span}


def test_every_valid_start_is_reachable(filled_store):
    rb = filled_store.window_sampler(3, 512, stride=2, generator=torch.Generator().manual_seed(1))
    seen = set()
    for _ in range(10):
        s = rb.sample()
        seen |= set(zip(s[keys.EPISODE][:, 0].tolist(), s[keys.FRAME_INDEX][:, 0].tolist(), strict=True))
    # span 5: episode 0 has 1 start, 1 has 8, 2 none, 3 has 26
    assert seen == {(0, 0)} | {(1, t) for t in range(8)} | {(3, t) for t in range(26)}


def test_is_init_is_left_as_stored(filled_store):
    s = filled_store.window_sampler(4, 256, generator=torch.Generator().manual_seed(2)).sample()
    assert torch.equal(s[keys.IS_INIT][..., 0], s[keys.FRAME_INDEX] == 0)
    assert not s[keys.IS_INIT][:, 0, 0].all(), "windows starting mid-episode must keep is_init False"


def test_anchored_windows_start_at_the_episode_start(filled_store):
    s = filled_store.window_sampler(4, 64, stride=3, anchor="start").sample()
    assert (s[keys.FRAME_INDEX][:, 0] == 0).all() and s[keys.IS_INIT][:, 0].all()
    _check_windows(s, 4, 3)


@pytest.mark.parametrize("balance", [False, True])
def test_call_anchored_windows_start_at_decision_frames(filled_store, balance):
    """anchor="call": every start is a multiple of the stride, and every such start whose span fits is drawn."""
    groups = {0: "a", 1: "a", 2: "b", 3: "b"} if balance else None
    rb = filled_store.window_sampler(2, 512, stride=4, anchor="call", balance_by=groups,
                                     generator=torch.Generator().manual_seed(3))
    seen = set()
    for _ in range(10):
        s = rb.sample()
        _check_windows(s, 2, 4)
        seen |= set(zip(s[keys.EPISODE][:, 0].tolist(), s[keys.FRAME_INDEX][:, 0].tolist(), strict=True))
    # span 5: episode 0 (5 frames) starts at 0; 1 (12) at 0, 4; 2 (3) none; 3 (30) at 0, 4, ..., 24
    assert seen == {(0, 0), (1, 0), (1, 4)} | {(3, t) for t in range(0, 25, 4)}


def test_short_episodes_are_padded_and_masked_when_not_strict(filled_store):
    rb = filled_store.window_sampler(6, 256, stride=2, anchor="start", strict_length=False)
    s = rb.sample()
    _check_windows(s, 6, 2, strict=False)
    by_episode = {int(e): m for e, m in zip(s[keys.EPISODE][:, 0], s[keys.WINDOW_MASK], strict=True)}
    assert by_episode[2].tolist() == [True, True, False, False, False, False]  # 3 frames: 0, 2
    assert by_episode[0].tolist() == [True, True, True, False, False, False]  # 5 frames: 0, 2, 4
    assert by_episode[3].all()
    # padded positions repeat the last real frame, so they hold valid data
    pad = ~s[keys.WINDOW_MASK]
    assert (s[keys.FRAME_INDEX][pad] == torch.tensor([2, 4])[(s[keys.EPISODE][pad] == 0).long()]).all()


def test_episode_subset_is_honoured(filled_store):
    split = filled_store.split_episodes(0.5, seed=0)
    for ids in (split.train, split.val):
        s = filled_store.window_sampler(1, 128, episodes=ids).sample()
        assert set(s[keys.EPISODE].flatten().tolist()) == set(ids.tolist())


def test_windows_too_long_for_every_episode_raise(filled_store):
    with pytest.raises(ValueError, match="no episode has the 31 frames a window of T=16 with stride 2 spans"):
        filled_store.window_sampler(16, 4, stride=2).sample()


def test_unknown_episode_ids_raise(filled_store):
    with pytest.raises(ValueError, match=r"episodes \[9\] are not in the storage"):
        filled_store.window_sampler(1, 4, episodes=[1, 9]).sample()


def test_field_selection_skips_images(filled_store):
    s = filled_store.window_sampler(2, 8, fields=[keys.ACTION_CHUNK]).sample()
    assert keys.IMAGES not in s and keys.ACTION_CHUNK in s
    assert s[keys.INSTRUCTION].tolist()[0][0].startswith("instruction")


def test_sampler_works_on_any_storage_with_an_episode_column():
    from tensordict import TensorDict
    from torchrl.data import TensorDictReplayBuffer, TensorStorage

    episode = torch.repeat_interleave(torch.arange(3), torch.tensor([4, 9, 6]))
    td = TensorDict({keys.EPISODE: episode, "x": torch.arange(19)}, [19])
    rb = TensorDictReplayBuffer(storage=TensorStorage(td), sampler=EpisodeWindowSampler(3, stride=3), batch_size=30)
    s = rb.sample()
    assert s.batch_size == (10, 3)
    assert (s[keys.EPISODE] == 1).all()  # only episode 1 spans 7 frames
    assert ((s["x"][:, 1:] - s["x"][:, :-1]) == 3).all()
    with pytest.raises(ValueError, match="not a multiple of the window"):
        rb.sample(31)


def test_bad_sampler_arguments():
    with pytest.raises(ValueError, match="stride must be >= 1"):
        EpisodeWindowSampler(2, stride=0)
    with pytest.raises(ValueError, match="anchor must be one of"):
        EpisodeWindowSampler(2, anchor="end")


def test_window_buffer_is_a_snapshot(filled_store, make_episode):
    rb = filled_store.window_sampler(1, 32)
    filled_store.add_episode(make_episode(40, tag=400.0), task="A", instruction="new", durable=False)
    assert rb.sample()[keys.EPISODE].max() <= 3
    assert DemoStore.open(filled_store.path).window_sampler(1, 256).sample()[keys.EPISODE].max() == 4


def test_balanced_sampling_gives_each_task_an_equal_share(filled_store):
    """Tasks B (episodes 0, 2: 5 + 3 frames) and A (1, 3: 12 + 30): unbalanced, B's share is its share of
    window starts (2 of 40 at T=4: episode 2 is too short); balanced, each task gets half."""
    tasks = filled_store.episode_tasks()
    assert tasks == {0: filled_store.task_id("B"), 1: filled_store.task_id("A"),
                     2: filled_store.task_id("B"), 3: filled_store.task_id("A")}
    plain = filled_store.window_sampler(4, 4000, generator=torch.Generator().manual_seed(0)).sample()
    balanced_rb = filled_store.window_sampler(4, 4000, generator=torch.Generator().manual_seed(0), balance_by=tasks)
    balanced = balanced_rb.sample()
    _check_windows(balanced, 4, 1)
    share_b = lambda s: (s[keys.EPISODE][:, 0] == 0).float().mean().item()  # noqa: E731 (episode 2 has no start)
    assert share_b(plain) == pytest.approx(2 / 40, abs=0.015)
    assert share_b(balanced) == pytest.approx(0.5, abs=0.03)
    # inside task A, starts stay uniform: episode 1 has 9 of A's 9 + 27 starts
    a = balanced[keys.EPISODE][:, 0][balanced[keys.EPISODE][:, 0] != 0]
    assert (a == 1).float().mean().item() == pytest.approx(9 / 36, abs=0.03)
    assert set(balanced[keys.FRAME_INDEX][:, 0][balanced[keys.EPISODE][:, 0] == 3].tolist()) == set(range(27))


def test_balance_by_must_map_every_episode(filled_store):
    rb = filled_store.window_sampler(4, 8, balance_by={0: "B", 1: "A"})
    with pytest.raises(ValueError, match=r"balance_by has no group for episodes \[3\]"):
        rb.sample()
