"""ButtonSequence-v1: press registration, re-arming, failure, the hold, the whitelist."""

import gymnasium as gym
import pytest
import torch

from recast_rl.envs.experts import ButtonExpert
from recast_rl.envs.experts.button_expert import Phase
from recast_rl.envs.tasks.button_base import HOLD_CALLS, episode_limit_steps
from recast_rl.envs.tasks.programs import NAMED_PROGRAMS
from tests.envs.tasks.conftest import ABOVE_TCP_Z, DOWN_TCP_Z

ENV = "ButtonSequence-v1"


def idx(driver, color):
    return driver.base.colors.index(color)


def test_press_registers_once_and_rearms_on_rise(make_driver):
    d = make_driver(ENV, sequence=["blue", "blue"])
    b = idx(d, "blue")
    d.goto(d.button_xyz(b, ABOVE_TCP_Z))
    assert d.press_log == []
    d.goto(d.button_xyz(b, DOWN_TCP_Z), steps=20)  # stay pushed down: still one press
    assert d.press_log == [b]
    assert d.base.progress.item() == 1
    assert not d.base._armed[0, b]
    d.goto(d.button_xyz(b, ABOVE_TCP_Z), steps=8)
    assert d.base._armed[0, b]
    d.goto(d.button_xyz(b, DOWN_TCP_Z), steps=8)
    assert d.press_log == [b, b]
    assert d.base.progress.item() == 2


def test_cap_follows_fingertip_and_springs_back(make_driver):
    d = make_driver(ENV, sequence=["blue"])
    b = idx(d, "blue")
    rest_z = d.base.button_caps[b].pose.p[0, 2].item()
    d.goto(d.button_xyz(b, DOWN_TCP_Z), steps=20)
    assert d.base.button_caps[b].pose.p[0, 2].item() < rest_z - 0.005
    d.goto(d.button_xyz(b, ABOVE_TCP_Z), steps=8)
    assert d.base.button_caps[b].pose.p[0, 2].item() == pytest.approx(rest_z)


def test_caps_left_alone_when_unmoved_are_where_redrawing_every_step_puts_them(make_driver):
    """_update_caps skips caps whose depression did not change; with the cache cleared before every step (every cap
    redrawn) the caps and the observation are the same at every step, through a press and a reset that moves them."""
    lazy, eager = (make_driver(ENV, seed=3, sequence=["blue", "orange"]) for _ in range(2))
    b = idx(lazy, "blue")

    def caps(d):
        return torch.stack([cap.pose.p[0] for cap in d.base.button_caps])  # [N, 3]

    redraws = []
    original = type(eager.base)._update_caps

    def redraw_all(self, depression):
        redraws.append(int((self._cap_depression == depression).all(0).sum()))  # caps the lazy path would skip
        self._cap_depression.fill_(float("nan"))
        original(self, depression)

    eager.base._update_caps = redraw_all.__get__(eager.base)
    for step, target in enumerate([ABOVE_TCP_Z] * 10 + [DOWN_TCP_Z] * 12 + [ABOVE_TCP_Z] * 8):
        for d in (lazy, eager):
            d.goto(d.button_xyz(b, target), steps=1)
        assert torch.equal(caps(lazy), caps(eager)), step
        assert torch.equal(lazy.base.memory_task_state(), eager.base.memory_task_state()), step
    assert lazy.press_log == eager.press_log == [b]
    assert sum(redraws) > 0  # some steps left caps alone on the lazy path (else this compared nothing)
    for d in (lazy, eager):
        d.env.reset(seed=4)
    assert not torch.equal(caps(lazy)[:, :2], torch.zeros_like(caps(lazy)[:, :2]))
    assert torch.equal(caps(lazy), caps(eager))
    assert torch.equal(caps(lazy)[:, :2], lazy.base.button_positions[0, :, :2])  # drawn over the moved buttons


def test_hovering_near_a_cap_is_no_press(make_driver):
    d = make_driver(ENV, sequence=["blue"])
    d.goto(d.button_xyz(idx(d, "blue"), ABOVE_TCP_Z), steps=25)
    assert d.press_log == []


def test_wrong_press_fails_and_terminates(make_driver):
    d = make_driver(ENV, sequence="T1")  # orange first
    d.press(idx(d, "blue"))
    assert d.info["fail"].item()
    assert d.terminated
    assert not d.info["success"].item()
    assert d.info["wrong_press"].item() and not d.info["extra_press"].item()
    assert d.info["progress"].item() == 0


def test_extra_press_after_program_fails(make_driver):
    d = make_driver(ENV, sequence=["orange"])
    d.press(idx(d, "orange"))
    assert d.base.program_complete().item() and not d.terminated
    # evaluation entries only: the program-complete state stays privileged
    assert set(d.info) == {"elapsed_steps", "success", "fail", "wrong_press", "extra_press", "progress"}
    assert d.info["progress"].item() == 1 and not d.info["fail"].item()
    d.press(idx(d, "orange"))
    assert d.info["fail"].item() and d.terminated and not d.info["success"].item()
    assert d.info["extra_press"].item() and not d.info["wrong_press"].item()
    assert d.info["progress"].item() == 1


def test_success_needs_the_hold(make_driver):
    d = make_driver(ENV, sequence=["orange", "blue"], chunk_size=4)
    d.press(idx(d, "orange"))
    d.goto(d.button_xyz(idx(d, "blue"), ABOVE_TCP_Z))
    d.goto(d.button_xyz(idx(d, "blue"), DOWN_TCP_Z), steps=1)
    while d.base.progress.item() < 2:
        d.goto(d.button_xyz(idx(d, "blue"), DOWN_TCP_Z), steps=1)
    hold = HOLD_CALLS * 4
    assert d.base.hold_steps == hold
    for _ in range(hold - 1):
        d.goto(d.button_xyz(idx(d, "blue"), ABOVE_TCP_Z), steps=1)
        assert not d.info["success"].item() and not d.terminated
    d.idle(1)
    assert d.info["success"].item() and d.terminated


def test_sequence_from_reset_options_and_instruction(make_driver):
    d = make_driver(ENV, sequence="T1")
    assert d.base.get_instructions() == ["press orange once, then blue twice"]
    d.env.reset(seed=1, options={"sequence": "T2"})
    assert d.base.get_instructions() == ["press blue once, then orange twice"]
    assert d.base.program[0, :3].tolist() == [idx(d, c) for c in NAMED_PROGRAMS["T2"]]


def test_unknown_colour_in_sequence_lists_valid_colours():
    with pytest.raises(ValueError, match=r"'red'.*valid colours for this env: \['orange', 'blue'\]"):
        gym.make(ENV, sequence=["red"], obs_mode="state")


def test_sampled_programs_follow_the_distribution(make_driver):
    d = make_driver(ENV, seed=0)
    lengths = set()
    for seed in range(12):
        d.env.reset(seed=seed)
        lengths.add(d.base.program_length.item())
    assert lengths <= {1, 2, 3, 4} and len(lengths) >= 3


def test_state_observation_is_the_whitelist(make_driver):
    d = make_driver(ENV, sequence="T1", colors=("orange", "blue", "green"))
    obs = d.base.get_obs(unflattened=True)
    assert set(obs["agent"]) == {"qpos"}  # no qvel, no controller state
    assert set(obs["extra"]) == {"tcp_pos", "button_pos", "button_color", "program"}
    layout = dict(d.base.task_state_layout())
    assert layout == {"button_pos": 3 * 2, "button_color": 3 * 3, "program": 4 * 3}
    flat = d.base.get_obs()
    assert flat.shape == (1, 9 + 3 + sum(layout.values()))
    assert torch.equal(flat[:, 12:], d.base.memory_task_state())
    assert torch.equal(flat[:, :12], d.base.proprio_state())


def test_different_histories_give_identical_observations(make_driver):
    d = make_driver(ENV, seed=3, sequence="T1")
    robot = d.base.agent.robot
    obs0, q0, v0 = d.base.get_obs(), robot.get_qpos().clone(), robot.get_qvel().clone()
    expert = ButtonExpert()
    expert.reset(d.env, seed=3)
    while not (d.base.progress.item() == 1 and expert._phase[0] == Phase.DWELL):
        d.step(expert.act(d.env))
    obs_after = d.base.get_obs()
    robot.set_qpos(q0)
    robot.set_qvel(v0)
    assert d.base.progress.item() == 1  # a different history ...
    assert torch.equal(d.base.get_obs(), obs0)  # ... and the same observation
    assert not torch.equal(obs_after, obs0)  # (the arm had moved: the test compares something)


def test_episode_limit_is_about_one_and_a_half_expert_lengths():
    assert episode_limit_steps(3, 8) == 160
    assert gym.spec(ENV).max_episode_steps == episode_limit_steps(4, 8)


def test_dense_reward_rises_with_progress_and_marks_failure(make_driver):
    d = make_driver(ENV, sequence=["orange", "orange"], reward_mode="dense")
    _, r0, *_ = d.env.step(torch.tensor([[0.0, 0.0, 0.0, -1.0]]))
    d.press(idx(d, "orange"))
    _, r1, *_ = d.env.step(torch.tensor([[0.0, 0.0, 0.0, -1.0]]))
    assert r1.item() > r0.item() + 0.5  # one press earns REWARD_PER_PRESS
    d.press(idx(d, "blue"))
    assert d.info["fail"].item()


def test_privileged_progress_is_the_only_extra_field_and_tracks_presses(make_driver):
    """The oracle arm's env: the task state gains a progress one-hot and the returning flag, which the
    whitelist check refuses."""
    d = make_driver(ENV, sequence="T1", privileged_progress=True)
    layout = dict(d.base.task_state_layout())
    assert layout == {"button_pos": 2 * 2, "button_color": 2 * 3, "program": 4 * 2, "privileged_progress": 5 + 1}
    obs = d.base.get_obs(unflattened=True)
    assert set(obs["extra"]) - {"tcp_pos", "button_pos", "button_color", "program"} == {"privileged_progress"}
    assert d.base.memory_task_state()[0, -6:].tolist() == [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    d.press(idx(d, "orange"))  # T1's first press: one correct press, and the arm is away from home
    assert d.base.memory_task_state()[0, -6:].tolist() == [0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    plain = make_driver(ENV, sequence="T1")  # off by default: the whitelist holds
    assert "privileged_progress" not in dict(plain.base.task_state_layout())


def test_returning_is_set_by_each_correct_press_and_cleared_back_home():
    """On the expert's T3 episodes (three presses of one button) the flag is set from each press until the arm
    is back home, and never at a decision: it tells the way back from a press from the way to the next one."""
    env = gym.make(ENV, sequence="T3", obs_mode="state", privileged_progress=True)
    base = env.unwrapped
    for seed in range(3):
        env.reset(seed=seed)
        expert = ButtonExpert()
        expert.reset(env, seed=seed)
        flags, done = [], False
        while not done:
            action = expert.act(env)
            assert not (expert.decision_frame[0] and base.returning[0])  # a decision is always made from home
            progress = int(base.progress[0])
            _, _, terminated, truncated, _ = env.step(action)
            done = bool(terminated[0] or truncated[0])
            pressed = int(base.progress[0]) > progress
            flags.append((pressed, bool(base.returning[0]), bool(base.tcp_at_home()[0])))
        assert sum(p for p, _, _ in flags) == 3
        for t, (pressed, returning, at_home) in enumerate(flags):
            if pressed:
                assert returning
            elif t > 0:  # otherwise the flag stays as it was until the arm is home
                assert returning == (flags[t - 1][1] and not at_home)
        assert [f[1] for f in flags].count(True) >= 3 * 2  # each return takes steps: the flag is seen
    env.close()


def test_privileged_progress_refuses_a_non_bool():
    with pytest.raises(ValueError, match="privileged_progress='yes'"):
        gym.make(ENV, sequence="T1", obs_mode="state", privileged_progress="yes")
