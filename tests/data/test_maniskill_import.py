"""Import of ManiSkill trajectory files, written here in RecordEpisode's layout."""

import json

import h5py
import numpy as np
import pytest
import torch

from recast_rl import keys
from recast_rl.data import DemoStore, StoreMismatchError
from recast_rl.data.maniskill_import import import_maniskill_trajectories

OBS_MAP = {
    keys.PROPRIO: ["agent/qpos"],
    keys.TASK_STATE: ["extra/tcp_pose[0:3]", "extra/goal_pos"],
    keys.camera_key("base_camera"): "sensor_data/base_camera/rgb",
}


def write_trajectories(path, lengths, successes):
    """A ManiSkill-format .h5 + .json pair (layout of mani_skill.utils.wrappers.RecordEpisode)."""
    episodes = []
    with h5py.File(path, "w") as f:
        for i, (n, ok) in enumerate(zip(lengths, successes, strict=True)):
            g = f.create_group(f"traj_{i}")
            t = np.arange(n + 1, dtype=np.float32)[:, None]  # [T+1, 1]
            obs = g.create_group("obs")
            obs.create_group("agent").create_dataset("qpos", data=np.repeat(t + 10 * i, 9, 1))
            obs["agent"].create_dataset("qvel", data=np.zeros((n + 1, 9), np.float32))
            extra = obs.create_group("extra")
            extra.create_dataset("tcp_pose", data=np.repeat(t, 7, 1))
            extra.create_dataset("goal_pos", data=np.repeat(-t, 3, 1))
            rgb = np.broadcast_to(np.arange(n + 1, dtype=np.uint8)[:, None, None, None], (n + 1, 8, 6, 3))
            obs.create_group("sensor_data").create_group("base_camera").create_dataset(
                "rgb", data=np.ascontiguousarray(rgb), compression="gzip"
            )
            g.create_dataset("actions", data=np.repeat(t[:n] + 100 * i, 4, 1))
            g.create_dataset("terminated", data=np.zeros(n, bool))
            g.create_dataset("truncated", data=np.zeros(n, bool))
            g.create_dataset("success", data=np.array([False] * (n - 1) + [ok]))
            g.create_group("env_states").create_dataset("actors", data=np.zeros((n + 1, 13), np.float32))
            episodes.append(
                {
                    "episode_id": i,
                    "episode_seed": 40 + i,
                    "control_mode": "pd_ee_delta_pos",
                    "elapsed_steps": n,
                    "reset_kwargs": {"seed": 40 + i},
                    "success": ok,
                }
            )
    meta = {
        "env_info": {
            "env_id": "PickCube-v1",
            "max_episode_steps": 50,
            "env_kwargs": {"obs_mode": "rgb", "control_mode": "pd_ee_delta_pos"},
        },
        "commit_info": {},
        "episodes": episodes,
    }
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


def test_import_into_a_new_store(tmp_path):
    h5 = write_trajectories(tmp_path / "trajectory.rgb.pd_ee_delta_pos.h5", [6, 4, 9], [True, False, True])
    report = import_maniskill_trajectories(
        h5, tmp_path / "store", obs_map=OBS_MAP, chunk_size=4, instruction="pick up the cube"
    )
    assert (report.imported, report.skipped_failures, report.frames) == (2, 1, 15)
    store = DemoStore.open(tmp_path / "store", chunk_size=4)
    assert [t.name for t in store.tasks] == ["PickCube-v1"] and store.tasks[0].next_seed == 43
    assert store.tasks[0].info["env_kwargs"]["obs_mode"] == "rgb"
    ep = store.episode(1)  # traj_2: T = 9 frames (the final observation is dropped)
    assert ep.batch_size == (9,)
    assert ep[keys.INSTRUCTION] == "pick up the cube"
    assert torch.equal(ep[keys.PROPRIO][:, 0], torch.arange(9.0) + 20)
    assert torch.equal(ep[keys.TASK_STATE][0], torch.tensor([0.0, 0, 0, 0, 0, 0]))
    assert torch.equal(ep[keys.TASK_STATE][2], torch.tensor([2.0, 2, 2, -2, -2, -2]))
    image = ep[keys.camera_key("base_camera")]
    assert image.shape == (9, 3, 8, 6) and image.dtype == torch.uint8
    assert image[:, 0, 0, 0].tolist() == list(range(9))
    assert torch.equal(ep[keys.ACTION][:, 0], torch.arange(9.0) + 200)
    assert torch.equal(ep[keys.ACTION_CHUNK][7, :, 0], torch.tensor([207.0, 208, 0, 0]))
    assert ep[keys.ACTION_CHUNK_MASK][7].tolist() == [True, True, False, False]


def test_import_appends_and_checks_the_store(tmp_path):
    h5 = write_trajectories(tmp_path / "a.h5", [5, 5], [True, True])
    import_maniskill_trajectories(h5, tmp_path / "store", obs_map=OBS_MAP, chunk_size=2, instruction="x")
    report = import_maniskill_trajectories(
        h5, tmp_path / "store", obs_map=OBS_MAP, instruction="y", task="other", success_only=False
    )
    assert report.imported == 2
    store = DemoStore.open(tmp_path / "store")
    assert [t.num_episodes for t in store.tasks] == [2, 2] and store.instructions == ["x", "y"]
    with pytest.raises(StoreMismatchError, match="task_state"):
        import_maniskill_trajectories(
            h5, tmp_path / "store", obs_map={**OBS_MAP, keys.TASK_STATE: "extra/goal_pos"}, instruction="x"
        )


def test_import_names_a_missing_observation(tmp_path):
    h5 = write_trajectories(tmp_path / "a.h5", [3], [True])
    with pytest.raises(
        KeyError, match=r"traj_0: obs source 'extra/obj_pose': no 'obj_pose' \(found \['goal_pos', 'tcp_pose'\]\)"
    ):
        import_maniskill_trajectories(
            h5, tmp_path / "store", obs_map={keys.PROPRIO: "extra/obj_pose"}, chunk_size=2, instruction="x"
        )


@pytest.mark.slow
def test_import_a_file_recorded_by_maniskill(tmp_path):
    """The real writer: ManiSkill's RecordEpisode on PickCube-v1 (state_dict observations)."""
    from recast_rl.envs.vulkan import ensure_vulkan

    ensure_vulkan()  # before mani_skill imports SAPIEN
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401
    from mani_skill.utils.wrappers import RecordEpisode

    env = gym.make("PickCube-v1", obs_mode="state_dict", control_mode="pd_ee_delta_pos", max_episode_steps=10)
    env = RecordEpisode(env, str(tmp_path), save_video=False, trajectory_name="traj", save_on_reset=True)
    lengths = (10, 6)
    for seed, n in enumerate(lengths):
        env.reset(seed=seed)
        for _ in range(n):
            env.step(env.action_space.sample())
    env.close()
    obs_map = {keys.PROPRIO: "agent/qpos", keys.TASK_STATE: ["extra/tcp_pose", "extra/goal_pos", "extra/is_grasped"]}
    report = import_maniskill_trajectories(
        tmp_path / "traj.h5", tmp_path / "store", obs_map=obs_map, chunk_size=4, instruction="pick", success_only=False
    )
    assert report.imported == 2
    store = DemoStore.open(tmp_path / "store")
    assert [e.length for e in store.episodes()] == list(lengths)
    with h5py.File(tmp_path / "traj.h5") as f:
        assert torch.equal(store.episode(1)[keys.ACTION], torch.as_tensor(f["traj_1/actions"][()]))
        assert torch.equal(store.episode(0)[keys.PROPRIO], torch.as_tensor(f["traj_0/obs/agent/qpos"][:10]))
    assert store.episode(0)[keys.TASK_STATE].shape == (10, 11)
    assert store.tasks[0].next_seed == 2
