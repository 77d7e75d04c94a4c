"""EnvConfig checks, YAML loading and the errors for unknown task ids / modes."""

from __future__ import annotations

import pytest

from recast_rl.envs.config import EnvConfig, available_env_configs, load_env_config
from recast_rl.envs.factory import make_base_env

SHIPPED = ("PickCube", "PickCubeSO100", "PushCube", "StackCube")


def test_shipped_configs_load():
    names = available_env_configs()
    assert set(SHIPPED) <= set(names)
    cfg = load_env_config("PickCube", {"chunk_size": 4})
    assert (cfg.task_id, cfg.robot, cfg.control_mode, cfg.chunk_size) == ("PickCube-v1", "panda", "pd_ee_delta_pos", 4)
    assert cfg.camera_size == (64, 64) and cfg.name == "PickCube"


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("obs_mode", "depth", "one of ['state', 'rgb', 'rgb+state']"),
        ("backend", "gpu", "physx_cuda"),
        ("chunk_size", 0, "int >= 1"),
        ("max_episode_steps", 2.5, "int >= 1"),
        ("camera_size", (64,), "two ints"),
        ("instructions", (), "non-empty"),
        ("num_envs", 4, "physx_cuda"),
    ],
)
def test_post_init_names_field_value_and_expectation(field, value, expected):
    with pytest.raises(ValueError) as err:
        EnvConfig(task_id="PickCube-v1", **{field: value})
    msg = str(err.value)
    assert f"EnvConfig.{field}={value!r}" in msg and expected in msg


def test_unknown_yaml_field_and_name():
    with pytest.raises(ValueError, match="unknown EnvConfig fields \\['horizon'\\]"):
        load_env_config("PickCube", {"horizon": 3})
    with pytest.raises(FileNotFoundError, match=r"available: .*PickCube"):
        load_env_config("NoSuchEnv")


def test_unknown_task_id_lists_valid_ones():
    with pytest.raises(ValueError, match=r"task_id='PickCube-v9'.*'PickCube-v1'"):
        make_base_env(EnvConfig(task_id="PickCube-v9"))


def test_unknown_control_mode_lists_valid_ones():
    with pytest.raises(ValueError, match=r"control_mode=.pd_banana. for task PushCube-v1; expected: .*pd_ee_delta_pos"):
        make_base_env(EnvConfig(task_id="PushCube-v1", control_mode="pd_banana"))


def test_wrong_robot_for_fixed_robot_task():
    with pytest.raises(ValueError, match="robot='panda' for task PickCubeSO100-v1"):
        make_base_env(EnvConfig(task_id="PickCubeSO100-v1", robot="panda", control_mode="pd_joint_delta_pos"))


def test_a_mapping_override_adds_to_the_env_configs_own():
    """``{"task_kwargs": {"program_in_state": False}}`` for every task keeps T1's ``sequence`` and the
    distribution's ``program_distribution`` (a replaced mapping made T1 the distribution: the main job's merged
    table then printed the distribution's memoryless ceiling for T1)."""
    from recast_rl.envs.config import load_env_configs

    configs = load_env_configs(["ButtonSequence-T1", "ButtonSequence"],
                               {"obs_mode": "state", "task_kwargs": {"program_in_state": False}},
                               {"ButtonSequence": {"task_kwargs": {"program_distribution": {"lengths": [1]}}}})
    assert configs["ButtonSequence-T1"].task_kwargs == {"sequence": "T1", "program_in_state": False}
    assert configs["ButtonSequence"].task_kwargs == {
        "program_distribution": {"lengths": [1], "exclude": ["T1", "T2", "T3"]}, "program_in_state": False}
    assert configs["ButtonSequence-T1"].obs_mode == "state"
