"""Every scripted expert succeeds: >= 95% on 100 seeds (slow), no failure on 10 seeds (default suite)."""

import gymnasium as gym
import pytest
import torch

from recast_rl.envs.experts import expert_task_ids, make_expert
from recast_rl.envs.experts.measure import measure_expert

CASES = [
    ("ButtonSequence-v1", {}),  # the training distribution: programs of length 1-4
    ("ButtonSequence-v1", {"sequence": "T1", "max_episode_steps": 160}),  # envs/ButtonSequence-T1.yaml
    ("ButtonSequence-v1", {"colors": ["orange", "blue", "green"]}),
    ("ButtonCount-v1", {}),
    ("RememberColor-v1", {}),
    ("PushCube-v1", {}),
    ("PickCube-v1", {}),
    ("StackCube-v1", {}),
]
FAST_CASES = [CASES[0], CASES[4], CASES[5], CASES[6], CASES[7]]  # ButtonCount shares the button expert
FAST_SEEDS, SLOW_SEEDS = 10, 100
FAST_FIRST_SEED = 1000  # disjoint from the seeds the slow run and the other tests use


@pytest.mark.parametrize(("task_id", "kwargs"), FAST_CASES, ids=[c[0] for c in FAST_CASES])
def test_expert_succeeds_on_10_seeds(task_id, kwargs):
    report = measure_expert(task_id, FAST_SEEDS, first_seed=FAST_FIRST_SEED, **kwargs)
    assert report.failed_seeds == (), f"{task_id} expert failed on seeds {report.failed_seeds}"


@pytest.mark.slow
@pytest.mark.parametrize(("task_id", "kwargs"), CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_expert_succeeds_on_100_seeds(task_id, kwargs):
    report = measure_expert(task_id, SLOW_SEEDS, **kwargs)
    assert report.success_rate >= 0.95, f"{task_id} {kwargs}: {report}"


def test_make_expert_names_the_known_tasks():
    with pytest.raises(KeyError, match="PushCube-v1"):
        make_expert("OpenCabinetDrawer-v1")
    assert "ButtonSequence-v1" in expert_task_ids()


def test_expert_refuses_other_control_modes():
    env = gym.make("PushCube-v1", obs_mode="state", control_mode="pd_joint_delta_pos")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="pd_ee_delta_pos"):
        make_expert("PushCube-v1").reset(env, seed=0)
    env.close()


def test_button_expert_action_shape_and_range():
    env = gym.make("ButtonSequence-v1", obs_mode="state", sequence="T1")
    env.reset(seed=0)
    expert = make_expert("ButtonSequence-v1")
    expert.reset(env, seed=0)
    action = expert.act(env)
    assert action.shape == (1, 4) and action.dtype == torch.float32
    assert action.abs().max() <= 1.0
    env.close()


def test_the_button_expert_dwells_zero_or_one_call_before_a_press():
    from recast_rl.envs.experts.button_expert import ButtonExpert

    assert {ButtonExpert()._draw_dwell(8) for _ in range(200)} == {0, 8}
