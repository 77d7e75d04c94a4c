"""LeRobot datasets <-> demo store: import, export, round trip, and refusals.

The source dataset is written by LeRobot itself (``LeRobotDataset.create`` + ``add_frame`` /
``save_episode``, a real AV1-encoded video of one 32x32 camera, 6-dim SO-101 state/action).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from recast_rl import keys
from recast_rl.data import DemoStore, action_chunks
from recast_rl.data.lerobot_export import export_lerobot_dataset, joint_feature_names
from recast_rl.data.lerobot_import import LeRobotFormatError, import_lerobot_dataset, so101_feature_map
from recast_rl.data.schema import key_str

pytest.importorskip("lerobot")

CAMERA = "wrist"
SIZE = 32
LENGTHS = (5, 9, 4)
TASKS = ("press the red button", "press the blue button", "press the red button")
FPS = 30
H = 4
IMAGE_TOL = 6.0  # mean |decoded - source| per frame, uint8 levels (AV1/yuv420p at 32x32)


def _state(e: int, t: int) -> np.ndarray:
    """Degrees for the body joints, 0-100 for the gripper (LeRobot's SO-101 units)."""
    return np.array([10.0 * e + t, -45.0 + t, 90.0 - t, 5.0 * e, -t, 20.0 + 5 * t], dtype=np.float32)


def _action(e: int, t: int) -> np.ndarray:
    return _state(e, t) + np.float32(0.5)


def _image(e: int, t: int) -> np.ndarray:
    """uint8 [H, W, 3]: a colour per (episode, frame) plus a horizontal ramp."""
    ramp = np.linspace(0, 60, SIZE, dtype=np.float32)[None, :, None]  # [1, W, 1]
    base = np.array([20 + 25 * t, 200 - 15 * t, 40 + 60 * e], dtype=np.float32)[None, None, :]
    return np.clip(base + ramp, 0, 255).astype(np.uint8).repeat(SIZE, 0)


@pytest.fixture(scope="module")
def lerobot_root(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("lerobot") / "so101_buttons"
    names = joint_feature_names(6)
    features = {
        "observation.state": {"dtype": "float32", "shape": (6,), "names": names},
        "action": {"dtype": "float32", "shape": (6,), "names": names},
        f"observation.images.{CAMERA}": {
            "dtype": "video",
            "shape": (SIZE, SIZE, 3),
            "names": ["height", "width", "channels"],
        },
    }
    dataset = LeRobotDataset.create("local/so101_buttons", FPS, features, root=root, robot_type="so101_follower")
    for e, length in enumerate(LENGTHS):
        for t in range(length):
            dataset.add_frame(
                {
                    "observation.state": _state(e, t),
                    "action": _action(e, t),
                    f"observation.images.{CAMERA}": _image(e, t),
                    "task": TASKS[e],
                }
            )
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.fixture(scope="module")
def imported(lerobot_root, tmp_path_factory):
    path = tmp_path_factory.mktemp("store") / "store"
    report = import_lerobot_dataset(lerobot_root, path, chunk_size=H)
    return DemoStore.open(path), report


def test_default_map_is_the_so101_one(lerobot_root):
    info = json.loads((lerobot_root / "meta" / "info.json").read_text())
    assert so101_feature_map(info) == {
        keys.PROPRIO: "observation.state",
        keys.ACTION: "action",
        keys.camera_key(CAMERA): f"observation.images.{CAMERA}",
    }
    assert info["features"]["action"]["names"][0] == "shoulder_pan.pos"


def test_import_values_boundaries_chunks_instructions(imported):
    store, report = imported
    assert (report.imported, report.frames) == (len(LENGTHS), sum(LENGTHS))
    assert store.chunk_size == H
    assert [e.length for e in store.episodes()] == list(LENGTHS)
    for e, length in enumerate(LENGTHS):
        ep = store.episode(e)
        assert ep.get_non_tensor(keys.INSTRUCTION) == TASKS[e]
        expected_state = torch.from_numpy(np.stack([_state(e, t) for t in range(length)]))  # [T, 6]
        expected_action = torch.from_numpy(np.stack([_action(e, t) for t in range(length)]))
        assert torch.equal(ep.get(keys.PROPRIO), expected_state)  # LeRobot units, unchanged
        assert torch.equal(ep.get(keys.ACTION), expected_action)
        chunk, mask = action_chunks(expected_action, H)
        assert torch.equal(ep.get(keys.ACTION_CHUNK), chunk)
        assert torch.equal(ep.get(keys.ACTION_CHUNK_MASK), mask)
        assert ep.get(keys.IS_INIT)[:, 0].tolist() == [True] + [False] * (length - 1)
        images = ep.get(keys.camera_key(CAMERA))  # [T, 3, H, W]
        assert images.dtype == torch.uint8 and images.shape == (length, 3, SIZE, SIZE)
        source = torch.from_numpy(np.stack([_image(e, t) for t in range(length)])).permute(0, 3, 1, 2).float()
        err = (images.float()[:, None] - source[None]).abs().mean((2, 3, 4))  # [T decoded, T source]
        assert err.diagonal().max() < IMAGE_TOL
        assert torch.equal(err.argmin(1), torch.arange(length))  # every frame lines up with its own step
    assert store.instructions == sorted(set(TASKS), key=TASKS.index)
    (task,) = store.tasks
    assert task.name == "local/so101_buttons" and task.info["fps"] == FPS and task.info["source"] == "lerobot"


def test_a_home_relative_root_and_lerobot_s_own_root(lerobot_root, tmp_path, monkeypatch):
    """``"~/..."`` (docs/so101.md's example) is expanded; ``root=None`` reads ``HF_LEROBOT_HOME / repo_id``."""
    from lerobot.utils import constants

    monkeypatch.setenv("HOME", str(lerobot_root.parent))
    home = import_lerobot_dataset("~/so101_buttons", tmp_path / "home", chunk_size=H, episodes=[0])
    monkeypatch.setattr(constants, "HF_LEROBOT_HOME", lerobot_root.parents[1])
    repo_id = f"{lerobot_root.parent.name}/{lerobot_root.name}"
    default = import_lerobot_dataset(None, tmp_path / "default", chunk_size=H, episodes=[0], repo_id=repo_id)
    assert home.frames == default.frames > 0
    assert DemoStore.open(tmp_path / "default").tasks[0].name == repo_id
    with pytest.raises(ValueError, match=r"root=None needs repo_id"):
        import_lerobot_dataset(None, tmp_path / "none", chunk_size=H)
    assert not (tmp_path / "none").exists()


def test_import_subset_and_resize(lerobot_root, tmp_path):
    path = tmp_path / "store"
    report = import_lerobot_dataset(lerobot_root, path, chunk_size=2, episodes=[2, 0], image_size=(16, 24))
    store = DemoStore.open(path)
    assert report.instructions == (TASKS[2], TASKS[0])
    assert [e.length for e in store.episodes()] == [LENGTHS[2], LENGTHS[0]]
    first = store.episode(0)
    assert first.get(keys.camera_key(CAMERA)).shape == (LENGTHS[2], 3, 16, 24)
    assert first.get(keys.PROPRIO)[0, 0].item() == pytest.approx(_state(2, 0)[0])


def test_export_then_reimport_round_trip(imported, tmp_path):
    store, _ = imported
    out = tmp_path / "exported"
    report = export_lerobot_dataset(store, out, fps=FPS)
    assert (report.episodes, report.frames) == (len(LENGTHS), sum(LENGTHS))
    assert not list(tmp_path.glob(".exported.tmp-*"))
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["robot_type"] == "so101_follower" and info["fps"] == FPS
    assert info["features"]["observation.state"]["names"] == joint_feature_names(6)
    again = tmp_path / "again"
    import_lerobot_dataset(out, again, chunk_size=H)
    back = DemoStore.open(again)
    assert [e.length for e in back.episodes()] == list(LENGTHS)
    for e in range(len(LENGTHS)):
        a, b = store.episode(e), back.episode(e)
        assert b.get_non_tensor(keys.INSTRUCTION) == a.get_non_tensor(keys.INSTRUCTION)
        for key in (keys.PROPRIO, keys.ACTION, keys.ACTION_CHUNK, keys.ACTION_CHUNK_MASK, keys.IS_INIT):
            assert torch.equal(a.get(key), b.get(key)), key
        err = (a.get(keys.camera_key(CAMERA)).float() - b.get(keys.camera_key(CAMERA)).float()).abs()
        assert err.mean((1, 2, 3)).max() < IMAGE_TOL  # a second encode, within codec tolerance


def test_export_of_rollout_episodes(tmp_path):
    """Episodes given as (TensorDict [T], instruction) pairs, e.g. recorded rollouts, two arms."""
    from tensordict import TensorDict

    length = 3
    ep = TensorDict(
        {
            keys.PROPRIO: torch.arange(length * 12, dtype=torch.float32).view(length, 12),
            keys.ACTION: -torch.arange(length * 12, dtype=torch.float32).view(length, 12),
            keys.camera_key("left_wrist"): torch.full((length, 3, SIZE, SIZE), 128, dtype=torch.uint8),
        },
        batch_size=[length],
    )
    out = tmp_path / "rollouts"
    export_lerobot_dataset([(ep, "stack the cubes")], out, fps=10, robot_type="bi_so_follower", vcodec="h264")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["action"]["names"][:2] == ["left_shoulder_pan.pos", "left_shoulder_lift.pos"]
    assert info["features"]["action"]["names"][6] == "right_shoulder_pan.pos"
    store_path = tmp_path / "store"
    import_lerobot_dataset(out, store_path, chunk_size=2)
    back = DemoStore.open(store_path).episode(0)
    assert torch.equal(back.get(keys.ACTION), ep.get(keys.ACTION))
    assert back.get_non_tensor(keys.INSTRUCTION) == "stack the cubes"


def test_image_features_stored_in_the_parquet(tmp_path):
    """``dtype: image`` (PNG frames inside the data parquet, ``--dataset.video=false``)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = joint_feature_names(6)
    features = {
        "observation.state": {"dtype": "float32", "shape": (6,), "names": names},
        "action": {"dtype": "float32", "shape": (6,), "names": names},
        "observation.images.top": {
            "dtype": "image",
            "shape": (SIZE, SIZE, 3),
            "names": ["height", "width", "channels"],
        },
    }
    root = tmp_path / "images"
    dataset = LeRobotDataset.create("local/images", FPS, features, root=root, use_videos=False)
    for e, length in enumerate((3, 2)):
        for t in range(length):
            dataset.add_frame(
                {"observation.state": _state(e, t), "action": _action(e, t), "observation.images.top": _image(e, t),
                 "task": TASKS[e]}
            )  # fmt: skip
        dataset.save_episode()
    dataset.finalize()
    import_lerobot_dataset(root, tmp_path / "store", chunk_size=2)
    ep = DemoStore.open(tmp_path / "store").episode(1)
    expected = torch.from_numpy(np.stack([_image(1, t) for t in range(2)])).permute(0, 3, 1, 2)
    assert torch.equal(ep.get(keys.camera_key("top")), expected)  # PNG: lossless
    assert torch.equal(ep.get(keys.ACTION)[:, 0], torch.tensor([_action(1, 0)[0], _action(1, 1)[0]]))


def test_refusals(lerobot_root, tmp_path):
    with pytest.raises(LeRobotFormatError, match="is not a LeRobot dataset root"):
        import_lerobot_dataset(tmp_path, tmp_path / "s", chunk_size=H)
    with pytest.raises(LeRobotFormatError, match=r"'observation\.effort': no such feature"):
        import_lerobot_dataset(
            lerobot_root,
            tmp_path / "s",
            chunk_size=H,
            feature_map={keys.ACTION: "action", keys.PROPRIO: "observation.effort"},
        )
    with pytest.raises(LeRobotFormatError, match="must map to an image key"):
        import_lerobot_dataset(
            lerobot_root,
            tmp_path / "s",
            chunk_size=H,
            feature_map={keys.ACTION: "action", keys.PROPRIO: f"observation.images.{CAMERA}"},
        )
    with pytest.raises(IndexError, match="episodes: 7 out of range"):
        import_lerobot_dataset(lerobot_root, tmp_path / "s", chunk_size=H, episodes=[7])
    with pytest.raises(FileExistsError):
        export_lerobot_dataset([], lerobot_root, fps=FPS)
    old = tmp_path / "old"
    (old / "meta").mkdir(parents=True)
    (old / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v2.0", "features": {}}))
    with pytest.raises(
        LeRobotFormatError, match=r"codebase_version is 'v2\.0', this importer reads \['v3\.0', 'v2\.1'\]"
    ):
        import_lerobot_dataset(old, tmp_path / "s", chunk_size=H)
    bad = _episode_with_nan()
    with pytest.raises(ValueError, match="non-finite"):
        export_lerobot_dataset([(bad, "x")], tmp_path / "nan", fps=FPS, vcodec="h264")
    assert not (tmp_path / "nan").exists()


def _write_v21(v3_root: Path, root: Path) -> None:
    """The same episodes in LeRobot's v2.1 layout (as LeRobot < 0.4 recorded it; LeRobot 0.4.4 no
    longer writes it): one parquet and one mp4 per episode, ``meta/episodes.jsonl`` and
    ``meta/tasks.jsonl``, per-episode timestamps from 0. The layout follows LeRobot's own
    ``convert_dataset_v21_to_v30.py``."""
    import av
    import pyarrow.parquet as pq

    info = json.loads((v3_root / "meta" / "info.json").read_text())
    info.update(
        codebase_version="v2.1",
        chunks_size=1000,
        data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
    )
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    frames = pq.read_table(next((v3_root / "data").rglob("*.parquet")))
    episode_index = frames.column("episode_index").to_numpy()
    tasks = pq.read_table(v3_root / "meta" / "tasks.parquet").to_pandas()
    lines = [
        json.dumps({"task_index": int(i), "task": t}) for t, i in zip(tasks.index, tasks["task_index"], strict=True)
    ]
    (root / "meta" / "tasks.jsonl").write_text("\n".join(lines) + "\n")
    episodes = []
    for e, length in enumerate(LENGTHS):
        data = root / info["data_path"].format(episode_chunk=0, episode_index=e)
        data.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(frames.filter(episode_index == e), data)
        video = root / info["video_path"].format(
            episode_chunk=0, video_key=f"observation.images.{CAMERA}", episode_index=e
        )
        video.parent.mkdir(parents=True, exist_ok=True)
        with av.open(str(video), "w") as container:
            stream = container.add_stream("h264", rate=FPS)
            stream.width = stream.height = SIZE
            stream.pix_fmt = "yuv420p"
            for t in range(length):
                container.mux(stream.encode(av.VideoFrame.from_ndarray(_image(e, t), format="rgb24")))
            container.mux(stream.encode())
        episodes.append(json.dumps({"episode_index": e, "tasks": [TASKS[e]], "length": length}))
    (root / "meta" / "episodes.jsonl").write_text("\n".join(episodes) + "\n")


def test_v21_import_matches_v30(lerobot_root, imported, tmp_path):
    v21 = tmp_path / "v21"
    _write_v21(lerobot_root, v21)
    import_lerobot_dataset(v21, tmp_path / "store", chunk_size=H)
    store, _ = imported
    back = DemoStore.open(tmp_path / "store")
    assert [e.length for e in back.episodes()] == list(LENGTHS)
    for e in range(len(LENGTHS)):
        a, b = store.episode(e), back.episode(e)
        assert b.get_non_tensor(keys.INSTRUCTION) == TASKS[e]
        for key in (keys.PROPRIO, keys.ACTION, keys.ACTION_CHUNK, keys.ACTION_CHUNK_MASK):
            assert torch.equal(a.get(key), b.get(key)), key
        source = torch.from_numpy(np.stack([_image(e, t) for t in range(LENGTHS[e])])).permute(0, 3, 1, 2).float()
        err = (b.get(keys.camera_key(CAMERA)).float()[:, None] - source[None]).abs().mean((2, 3, 4))
        assert err.diagonal().max() < IMAGE_TOL and torch.equal(err.argmin(1), torch.arange(LENGTHS[e]))


def _episode_with_nan():
    from tensordict import TensorDict

    action = torch.zeros(2, 6)
    action[1, 3] = float("nan")
    return TensorDict({keys.PROPRIO: torch.zeros(2, 6), keys.ACTION: action}, batch_size=[2])


def test_a_data_parquet_without_a_mapped_column_is_named(lerobot_root, tmp_path):
    """The column dropped from the file (info.json still lists it) was read as None values: "can't convert
    np.ndarray of type numpy.object_"."""
    import shutil

    import pyarrow.parquet as pq

    root = tmp_path / "no_state"
    shutil.copytree(lerobot_root, root)
    for file in (root / "data").rglob("*.parquet"):
        pq.write_table(pq.read_table(file).drop(["observation.state"]), file)
    with pytest.raises(LeRobotFormatError, match=r"file-000\.parquet: the data table has no column "
                                                 r"'observation\.state' \(read as proprio\); expected every data "
                                                 r"parquet to hold the columns \['observation\.state', 'action'"):
        import_lerobot_dataset(root, tmp_path / "store", chunk_size=H)
    assert not (tmp_path / "store").exists()


def test_a_second_import_of_one_dataset_into_a_store_is_refused(lerobot_root, tmp_path):
    """It used to append the episodes again: 6 from 3, with copies on both sides of the train/val split."""
    path = tmp_path / "store"
    import_lerobot_dataset(lerobot_root, path, chunk_size=H, episodes=[0])
    with pytest.raises(FileExistsError, match=r"already holds 1 episodes imported from .*so101_buttons \(task "
                                              r"'local/so101_buttons', the same source_fingerprint"):
        import_lerobot_dataset(lerobot_root, path, chunk_size=H)
    with DemoStore.open(path) as store, pytest.raises(FileExistsError, match="importing it again"):
        import_lerobot_dataset(lerobot_root, store, task="again")  # under another task name too
    assert DemoStore.open(path).num_episodes == 1


def test_export_keeps_the_task_state_and_names_the_fields_it_leaves_out(tmp_path, caplog):
    """The default map dropped task_state without a word: it is exported as LeRobot's
    observation.environment_state (and imported back), and a field no feature takes is named in a warning."""
    from tensordict import TensorDict

    length = 3
    ep = TensorDict({keys.PROPRIO: torch.zeros(length, 6), keys.ACTION: torch.ones(length, 6),
                     keys.TASK_STATE: torch.arange(length * 5, dtype=torch.float32).view(length, 5),
                     keys.PROGRESS: torch.zeros(length, 1, dtype=torch.int64)}, batch_size=[length])
    out = tmp_path / "exported"
    with caplog.at_level(logging.WARNING, logger="recast_rl.data.lerobot_export"):
        report = export_lerobot_dataset([(ep, "press")], out, fps=FPS, vcodec="h264")
    assert "observation.environment_state" in report.features
    assert f"fields ['{key_str(keys.PROGRESS)}'] are not exported" in caplog.text
    import_lerobot_dataset(out, tmp_path / "back", chunk_size=2)
    back = DemoStore.open(tmp_path / "back").episode(0)
    assert torch.equal(back.get(keys.TASK_STATE), ep.get(keys.TASK_STATE))
