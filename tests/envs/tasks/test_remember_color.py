"""RememberColor-v1: the cue is visible only at the start, the arm is held meanwhile."""

import torch

from recast_rl.envs.tasks.button_base import HIDDEN_Z
from recast_rl.envs.tasks.programs import PALETTE

ENV = "RememberColor-v1"


def cue_field(driver):
    start = sum(w for name, w in driver.base.task_state_layout() if name != "cue")
    return driver.base.memory_task_state()[0, start:]


def test_cue_visible_only_during_the_first_call(make_driver):
    d = make_driver(ENV, cue="green", chunk_size=4)
    green = list(PALETTE).index("green")
    assert cue_field(d).tolist() == torch.nn.functional.one_hot(torch.tensor(green), len(PALETTE)).tolist()
    light = d.base.cue_lights[d.base.colors.index("green")]
    assert light.pose.p[0, 2].item() > 0
    d.idle(3)
    assert cue_field(d).sum().item() == 1
    d.idle(1)  # 4 = H steps: the second policy call sees no cue
    assert cue_field(d).sum().item() == 0
    assert light.pose.p[0, 2].item() == HIDDEN_Z
    assert "program" not in dict(d.base.task_state_layout())


def test_arm_is_held_during_the_cue(make_driver):
    d = make_driver(ENV, cue="blue", chunk_size=8)
    tcp0 = d.base.agent.tcp.pose.p.clone()
    for _ in range(8):
        d.step(torch.tensor([[1.0, 1.0, -1.0, 1.0]]))
    assert torch.linalg.norm(d.base.agent.tcp.pose.p - tcp0) < 0.01
    d.step(torch.tensor([[1.0, 1.0, -1.0, 1.0]]))
    assert torch.linalg.norm(d.base.agent.tcp.pose.p - tcp0) > 0.01


def test_cued_press_succeeds_other_fails(make_driver):
    d = make_driver(ENV, cue="orange")
    d.idle(d.base.cue_steps)
    d.press(d.base.colors.index("orange"))
    d.idle(d.base.hold_steps)
    assert d.info["success"].item()
    assert d.info["progress"].item() == 1 and not d.info["fail"].item()
    d.env.reset(seed=1, options={"cue": "blue"})
    d.idle(d.base.cue_steps)
    d.press(d.base.colors.index("green"))
    assert d.info["fail"].item() and d.terminated
    assert d.info["wrong_press"].item() and not d.info["extra_press"].item()  # the wrong colour


def test_second_press_after_the_cued_one_is_an_extra_press(make_driver):
    d = make_driver(ENV, cue="blue")
    d.idle(d.base.cue_steps)
    d.press(d.base.colors.index("blue"))
    assert d.info["progress"].item() == 1 and not d.terminated
    d.press(d.base.colors.index("blue"))
    assert d.info["fail"].item() and d.terminated and not d.info["success"].item()
    assert d.info["extra_press"].item() and not d.info["wrong_press"].item()


def test_observation_after_cue_does_not_depend_on_it(make_driver):
    d = make_driver(ENV, seed=5, cue="orange")
    d.idle(d.base.cue_steps)
    a = d.base.get_obs()
    d.env.reset(seed=5, options={"cue": "blue"})
    d.idle(d.base.cue_steps)
    assert torch.equal(d.base.get_obs(), a)
    assert d.base.get_instructions() == ["press the button of the colour shown at the start"]
