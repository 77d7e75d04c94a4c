"""The button tasks' CPU ``pd_ee_delta_pos`` controller gives ManiSkill's drive targets (float32 rounding apart)."""

import gymnasium as gym
import pytest
import torch
from mani_skill.agents.controllers.pd_ee_pose import PDEEPosController

import recast_rl.envs.tasks  # noqa: F401  (registers the tasks)
from recast_rl.envs.cpu_controller import CpuEEDeltaPosController, CpuPanda


@pytest.fixture
def env():
    env = gym.make("ButtonSequence-v1", obs_mode="state", sim_backend="physx_cpu", sequence="T1")
    env.reset(seed=5)
    yield env
    env.close()


def arm_of(env) -> CpuEEDeltaPosController:
    return env.unwrapped.agent.controller.controllers["arm"]


def test_button_tasks_build_the_cpu_panda_and_keep_the_uid(env):
    assert type(env.unwrapped.agent) is CpuPanda
    assert env.unwrapped.robot_uids == "panda"  # the table scene's rest pose reads the uid
    assert type(arm_of(env)) is CpuEEDeltaPosController and arm_of(env).shortcut_applies()


@pytest.mark.parametrize("frame", ["root_translation", "body_translation"])
def test_drive_targets_match_maniskills_controller_along_a_trajectory(env, frame):
    arm = arm_of(env)
    arm.config.frame = frame
    torch.manual_seed(0)
    actions = torch.rand(60, 4) * 2 - 1  # [steps, xyz + gripper], the full normalised range
    worst = 0.0
    for action in actions:
        PDEEPosController.set_action(arm, action[None, :3])
        reference = arm._target_qpos.clone()
        arm.set_action(action[None, :3])
        assert not torch.equal(reference, arm._start_qpos)  # the step moves the arm
        worst = max(worst, (arm._target_qpos - reference).abs().max().item())
        env.step(action)
    assert worst < 1e-5, worst


def test_other_control_settings_run_maniskills_set_action(env):
    arm = arm_of(env)
    arm.config.use_target = True
    arm._target_pose = arm.ee_pose_at_base
    assert not arm.shortcut_applies()
    action = torch.tensor([[0.5, -0.5, 0.2]])
    arm.set_action(action)
    fallback = arm._target_qpos.clone()
    arm._target_pose = arm.ee_pose_at_base
    PDEEPosController.set_action(arm, action)
    assert torch.equal(fallback, arm._target_qpos)
