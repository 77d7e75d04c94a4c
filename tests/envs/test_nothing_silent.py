"""Nothing silent in the envs: bad actions, reset keywords and reset options are refused before anything
steps or resets, with a message naming the field, the value received and the form expected;
out-of-range actions are clipped, counted and logged once per episode; actions needing grad are fine.

Items: 1 (chunk length), 2 (non-finite), 3 (clip count), 19 (action shape), 26 (grad), 14 (reset
seed), 7 + 18 (button programs in reset options), 4 (the task's chunk_size) and 6 (a str where a list is
expected) in the env config.
"""

from __future__ import annotations

import logging

import gymnasium as gym
import pytest
import torch

from recast_rl import keys
from recast_rl.envs.checks import check_action_chunk
from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import attach_policy, make_env, task_kwargs
from recast_rl.envs.maniskill import CLIPPED_KEY
from recast_rl.envs.tasks.programs import resolve_program
from recast_rl.envs.transforms import ChunkedActions
from tests.support.recipes import run_recipe

H, D_A = 8, 4  # ButtonSequence-T1: chunk_size 8, pd_ee_delta_pos (xyz + gripper)
INF, NAN = float("inf"), float("nan")


@pytest.fixture(scope="module")
def env():
    env = make_env(load_env_config("ButtonSequence-T1", {"obs_mode": "state"}))
    yield env
    env.close()


def _sim_steps(env) -> int:
    return int(env.base_env._sim.elapsed_steps.reshape(-1)[0])


def _with(value: float, step: int = 5) -> torch.Tensor:
    chunk = torch.zeros(H, D_A)
    chunk[step, 0] = value
    return chunk


def test_the_chunked_env_spec_says_H_by_d_a(env):
    assert env.action_spec.shape == (H, D_A)  # was [-1, d_a]: any length ran
    assert env.rand_action(env.reset()).get(keys.ACTION).shape == (H, D_A)


@pytest.mark.parametrize(("chunk", "message"), [
    # another chunk length
    (torch.zeros(12, D_A), r"'action' has shape \[12, 4\]; expected \[8, 4\]: a chunk of 12 actions, this env runs "
                           r"exactly H=8"),
    (torch.zeros(9, D_A), r"'action' has shape \[9, 4\]; expected \[8, 4\]: a chunk of 9 actions"),
    # another action width, one action without the chunk dimension, an extra dimension
    (torch.zeros(H, 3), r"'action' has shape \[8, 3\]; expected \[8, 4\]: actions of width 3, this env's actions "
                        r"have d_a=4"),
    (torch.zeros(D_A), r"'action' has shape \[4\]; expected \[8, 4\]: one action without the chunk dimension"),
    (torch.zeros(1, H, D_A), r"'action' has shape \[1, 8, 4\]; expected \[8, 4\]"),
    # a non-finite entry anywhere in the chunk, refused before its first step
    (_with(INF), r"'action' holds 1 non-finite entries \(e\.g\. \[inf\]\) at chunk steps \[5\]; expected finite"),
    (_with(-INF, step=0), r"non-finite entries \(e\.g\. \[-inf\]\) at chunk steps \[0\]"),
    (_with(NAN, step=7), r"non-finite entries \(e\.g\. \[nan\]\) at chunk steps \[7\]"),
], ids=["length-12", "length-9", "width-3", "no-chunk-dim", "extra-dim", "inf", "-inf", "nan"])
def test_a_bad_chunk_is_refused_before_anything_steps(env, chunk, message):
    td = env.reset()
    td = env.step(td.set(keys.ACTION, torch.zeros(H, D_A)))["next"]  # one good call: 8 steps
    steps = _sim_steps(env)
    with pytest.raises(ValueError, match=message) as err:
        env.step(td.clone().set(keys.ACTION, chunk))
    assert "nothing was stepped" in str(err.value)
    assert _sim_steps(env) == steps == H
    assert env.step(td.set(keys.ACTION, torch.zeros(H, D_A)))["next", keys.STEP_COUNT].item() == 2 * H  # still usable


@pytest.mark.parametrize(("action", "message"), [
    (torch.zeros(3), r"action has shape \[3\]; expected \[4\]"),
    (torch.zeros(1, 1), r"action has shape \[1, 1\]; expected \[4\]"),
    (torch.tensor([0.0, INF, 0.0, 0.0]), r"action holds 1 non-finite entries \(e\.g\. \[inf\]\); expected finite"),
    (torch.tensor([NAN, 0.0, 0.0, 0.0]), r"action holds 1 non-finite entries \(e\.g\. \[nan\]\)"),
], ids=["width-3", "shape-1x1", "inf", "nan"])
def test_the_base_env_refuses_a_bad_action_itself(env, action, message):
    """ManiSkillEnv on its own (no ChunkedActions): the same refusals, naming ManiSkillEnv and the task."""
    base = env.base_env
    td = base.reset()
    with pytest.raises(ValueError, match=r"ManiSkillEnv\(ButtonSequence-v1\): " + message) as err:
        base.step(td.set(keys.ACTION, action))
    assert "nothing was stepped" in str(err.value)
    assert _sim_steps(env) == 0


def test_out_of_range_actions_are_clipped_counted_and_logged_once_per_episode(env, caplog):
    env.set_seed(3)
    td = env.reset()
    assert td.get(CLIPPED_KEY).tolist() == [0]
    with caplog.at_level(logging.DEBUG, logger="recast_rl.envs.maniskill"):
        td = env.step(td.set(keys.ACTION, _with(1e3)))["next"]
        assert td.get(CLIPPED_KEY).tolist() == [1]  # one entry of one step
        big = _with(1e3)
        big[2, 1] = -50.0
        td = env.step(td.set(keys.ACTION, big))["next"]
        assert td.get(CLIPPED_KEY).tolist() == [3]  # the episode's total
    logged = [r for r in caplog.records if "clipped" in r.getMessage()]
    assert len(logged) == 1  # once per episode, naming the action, the bounds and the entry
    assert logged[0].levelno == logging.DEBUG  # an evaluation warns once for all its episodes (tests/evaluation)
    assert "1000.0" in logged[0].getMessage() and "low=[-1.0, -1.0, -1.0, -1.0]" in logged[0].getMessage()
    clipped_proprio = td.get(keys.PROPRIO).clone()

    caplog.clear()
    env.set_seed(3)
    td = env.reset()
    assert td.get(CLIPPED_KEY).tolist() == [0]  # a new episode counts from 0
    edge = _with(1.0)
    td = env.step(td.set(keys.ACTION, edge))["next"]
    edge[2, 1] = -1.0
    td = env.step(td.set(keys.ACTION, edge))["next"]
    assert td.get(CLIPPED_KEY).tolist() == [0] and not caplog.records  # in range: nothing counted or logged
    assert torch.equal(td.get(keys.PROPRIO), clipped_proprio)  # 1e3 ran exactly as the bound 1.0


def test_an_action_that_requires_grad_steps(env):
    """a policy called outside torch.no_grad() in a plain loop; the env detaches (actions are data)."""
    from recast_rl.policy import RecastPolicy

    cfg = load_env_config("ButtonSequence-T1", {"obs_mode": "state"})
    policy = RecastPolicy.from_env(env, "tiny", "shared", chunk_size=H)
    stack = make_env(cfg)
    try:
        attach_policy(stack, cfg, policy)
        td = policy(stack.reset())
        assert td.get(keys.ACTION).requires_grad  # what used to fail inside ManiSkill
        out = stack.step(td)["next"]
        assert out.get(keys.STEP_COUNT).item() == H
    finally:
        stack.close()


def test_a_parallel_env_checks_and_detaches_chunks_before_the_workers_see_them():
    """``num_workers=1``: the batch [1] of chunks is checked before ParallelEnv copies it to its worker."""
    stack = make_env(load_env_config("ButtonSequence-T1", {"obs_mode": "state"}), num_workers=1)
    try:
        td = stack.reset()
        assert stack.action_spec.shape == (1, H, D_A)
        with pytest.raises(ValueError, match=r"'action' has shape \[1, 12, 4\]; expected \[1, 8, 4\]: a chunk of 12 "
                                             r"actions.*nothing was stepped"):
            stack.step(td.clone().set(keys.ACTION, torch.zeros(1, 12, D_A)))
        with pytest.raises(ValueError, match=r"non-finite entries \(e\.g\. \[inf\]\) at chunk steps \[5\]"):
            stack.step(td.clone().set(keys.ACTION, _with(INF)[None]))
        grad = torch.zeros(1, H, D_A, requires_grad=True)
        out = stack.step(td.set(keys.ACTION, grad * 2))["next"]
        assert out.get(keys.STEP_COUNT).tolist() == [[H]]  # the refused chunks stepped nothing
    finally:
        stack.close()


def test_reset_seed_is_refused_pointing_to_set_seed(env):
    """TorchRL seeds with set_seed (every ParallelEnv worker its own seed); reset(seed=) is refused."""
    td = env.step(env.reset().set(keys.ACTION, torch.zeros(H, D_A)))["next"]
    with pytest.raises(TypeError, match=r"reset\(seed=1\) is not supported; expected env\.set_seed\(1\) then "
                                        r"env\.reset\(\)"):
        env.reset(seed=1)
    with pytest.raises(TypeError, match=r"reset\(\) got keyword\(s\) \['sede'\] it would ignore; "
                                        r"expected \['options'\]"):
        env.reset(sede=1)
    assert _sim_steps(env) == H  # not reset
    assert env.step(td.set(keys.ACTION, torch.zeros(H, D_A)))["next", keys.STEP_COUNT].item() == 2 * H

    env.set_seed(1)
    a = env.reset().get(keys.TASK_STATE)
    env.set_seed(1)
    assert torch.equal(env.reset().get(keys.TASK_STATE), a)  # the documented way seeds


BAD_SEQUENCES = [
    ({"orange": 1, "blue": 2}, r"sequence=\{'orange': 1, 'blue': 2\} is invalid: a dict; expected a named program "
                               r"\['T1', 'T2', 'T3'\] or a list/tuple of colour names"),
    (5, r"sequence=5 is invalid: a int; expected a named program"),
    (["orange", 1], r"sequence=\['orange', 1\] is invalid: entries of types \['int', 'str'\]; expected a named"),
    ({"orange", "blue"}, r"is invalid: a set; expected"),
]


@pytest.mark.parametrize(("sequence", "message"), BAD_SEQUENCES, ids=["dict", "int", "list-with-int", "set"])
def test_a_program_must_be_a_name_or_a_list_of_colours(sequence, message):
    with pytest.raises(ValueError, match=message):
        resolve_program(sequence, ("orange", "blue"))


@pytest.mark.parametrize(("sequence", "message"), BAD_SEQUENCES[:2], ids=["dict", "int"])
def test_reset_options_with_a_bad_sequence_are_refused_before_the_reset(env, sequence, message):
    """through the project's TorchRL env (options are passed to the task) and the gym env."""
    td = env.step(env.reset(options={"sequence": "T3"}).set(keys.ACTION, torch.zeros(H, D_A)))["next"]
    assert td[keys.INSTRUCTION] == "press blue three times"
    with pytest.raises(ValueError, match=message):
        env.reset(options={"sequence": sequence})
    assert _sim_steps(env) == H  # nothing was reset
    with pytest.raises(ValueError, match=r"reset\(options=\['T1'\]\) is invalid: expected a dict"):
        env.reset(options=["T1"])

    sim = gym.make("ButtonSequence-v1", obs_mode="state")
    try:
        sim.reset(seed=0, options={"sequence": ["orange", "blue"]})
        sim.step(torch.zeros(1, D_A))
        with pytest.raises(ValueError, match=message):
            sim.reset(options={"sequence": sequence})
        assert int(sim.unwrapped.elapsed_steps[0]) == 1  # the episode was not touched
        assert sim.unwrapped.program_length.tolist() == [2]
    finally:
        sim.close()


def test_chunk_checks_need_no_simulator():
    """check_action_chunk on a batch [2] and ChunkedActions' own argument checks."""
    ok = torch.zeros(2, H, D_A, requires_grad=True)
    out = check_action_chunk(ok, (2,), H, D_A)
    assert out.shape == (2, H, D_A) and not out.requires_grad
    with pytest.raises(ValueError, match=r"'action' has shape \[3, 8, 4\]; expected \[2, 8, 4\]"):
        check_action_chunk(torch.zeros(3, H, D_A), (2,), H, D_A)
    assert check_action_chunk(torch.zeros(2, 5, D_A), (2,), None, D_A).shape == (2, 5, D_A)  # chunk_size=None: any H
    with pytest.raises(ValueError, match=r"'action' is a list; expected a tensor of shape \[2, 8, 4\]"):
        check_action_chunk([[0.0] * D_A] * H, (2,), H, D_A)
    with pytest.raises(ValueError, match=r"chunk_size=0 is invalid: expected an int >= 1"):
        ChunkedActions(chunk_size=0)
    with pytest.raises(ValueError, match=r"dim=2 is invalid: expected 1"):
        ChunkedActions(dim=2)


# --- EnvConfig.chunk_size vs task_kwargs.chunk_size; a str where a list is expected ----------
def test_an_env_config_whose_task_chunk_size_differs_is_refused(tmp_path):
    """the button tasks' success hold is 2 of task_kwargs['chunk_size'] env steps; another H than the
    policy's built an env whose hold was wrong. Now the factory passes EnvConfig.chunk_size to the task; a
    config (an old YAML) that still sets another task H is refused when built, so no env and no store."""
    expected = (r"EnvConfig\.task_kwargs\['chunk_size'\]=8 is invalid: expected EnvConfig\.chunk_size=4 \(the task's "
                r"success hold is counted in the policy's calls")
    with pytest.raises(ValueError, match=expected):
        load_env_config("ButtonSequence", {"chunk_size": 4, "task_kwargs": {"chunk_size": 8}})  # as the old YAML
    assert task_kwargs(load_env_config("ButtonSequence", {"chunk_size": 4}))["chunk_size"] == 4  # one source
    assert load_env_config("ButtonSequence", {"chunk_size": 4, "task_kwargs": {"chunk_size": 4}}).chunk_size == 4
    assert "chunk_size" not in task_kwargs(load_env_config("PickCube", {"chunk_size": 4}))  # PickCube takes none
    out = tmp_path / "store"
    with pytest.raises(ValueError, match=expected):
        run_recipe("collect_demos", ["env=ButtonSequence", "episodes=1", f"out_dir={out}", "obs_mode=state",
                                     "++env.chunk_size=4", "++env.task_kwargs.chunk_size=8"])
    assert not out.exists()


@pytest.mark.parametrize(("overrides", "message"), [
    ({"instructions": "push the cube"}, r"EnvConfig\.instructions='push the cube' is invalid: expected a list \(of "
                                        r"str, e.g\. \['push the cube'\]\), not a str"),
    ({"camera_size": "64"}, r"EnvConfig\.camera_size='64' is invalid: expected a list \(\[height, width\]\), not a "
                            r"str"),
    ({"camera_size": 64}, r"EnvConfig\.camera_size=64 is invalid: expected a list \(\[height, width\]\), not a int"),
    ({"task_kwargs": "sequence"}, r"EnvConfig\.task_kwargs='sequence' is invalid: expected a mapping, not a str"),
    ({"pad_to": "task_state"}, r"EnvConfig\.pad_to='task_state' is invalid: expected a mapping, not a str"),
    ({"pad_offset": ["task_state"]}, r"EnvConfig\.pad_offset=\['task_state'\] is invalid: expected a mapping"),
], ids=["instructions-str", "camera_size-str", "camera_size-int", "task_kwargs-str", "pad_to-str", "pad_offset-list"])
def test_a_str_where_a_list_is_expected_is_refused(tmp_path, overrides, message):
    """``instructions: "push the cube"`` became 13 one-letter instructions; now every list-typed
    (and mapping-typed) EnvConfig field refuses another type, before any env or store exists."""
    with pytest.raises(ValueError, match=message):
        load_env_config("PickCube", overrides)
    name, value = next(iter(overrides.items()))
    out = tmp_path / "store"
    with pytest.raises(ValueError, match=message):
        run_recipe("collect_demos", ["env=PickCube", "episodes=1", f"out_dir={out}", "obs_mode=state",
                                     f"++env.{name}={value!r}" if isinstance(value, str) else
                                     f"++env.{name}={value}"])
    assert not out.exists()
    assert load_env_config("PickCube", {"instructions": ["push the cube"]}).instructions == ("push the cube",)


# --- the task's keywords; the policy's cameras -----------------------------------------------------------
@pytest.mark.parametrize("num_workers", [0, 2])
def test_an_unknown_task_keyword_is_refused_before_the_env_is_built(monkeypatch, num_workers):
    """ManiSkill said "unexpected keyword argument 'banana'"; now the config field, the key and what the task's
    constructor takes are named, in this process (not a worker) and before a simulator starts."""
    from recast_rl.envs import factory

    monkeypatch.setattr(factory, "ManiSkillEnv", lambda *a, **k: pytest.fail("an env was built"))
    cfg = load_env_config("PushCube", {"task_kwargs": {"banana": 3}})
    with pytest.raises(ValueError, match=r"EnvConfig\.task_kwargs\['banana'\]=3 is invalid: expected a keyword of "
                                         r"PushCubeEnv\.__init__ \(PushCube-v1\): one of \[.*'robot_init_qpos_noise'"):
        make_env(cfg, num_workers=num_workers)
    with pytest.raises(ValueError, match=r"task_kwargs\['obs_mode'\]='rgb' .*'obs_mode' is set by EnvConfig\.obs_mode"):
        make_env(load_env_config("PushCube", {"task_kwargs": {"obs_mode": "rgb"}}))


def test_the_shipped_env_configs_pass_the_task_keyword_check():
    from recast_rl.envs.config import available_env_configs
    from recast_rl.envs.factory import check_task_kwargs, register_project_tasks

    register_project_tasks()
    for name in available_env_configs():
        check_task_kwargs(load_env_config(name))  # their task_kwargs are all the tasks' own keywords
    assert "sequence" in task_kwargs(load_env_config("ButtonSequence-T1"))


def test_a_policy_reading_a_camera_the_env_lacks_is_refused_naming_the_env_cameras():
    """An SO-101 env with obs_mode=rgb observes ``wrist``; a policy of camera ``front`` was accepted and failed at
    its first call with "got NoneType"."""
    from torchrl.data import Bounded
    from torchrl.envs import TransformedEnv

    from recast_rl.envs.factory import require_policy_observation_widths
    from recast_rl.policy import RecastPolicy
    from tests.support.toy_env import ToyEnv

    toy = ToyEnv((5,))
    spec = toy.observation_spec.clone()
    spec[keys.camera_key("wrist")] = Bounded(0, 255, shape=(1, 3, 32, 32), dtype=torch.uint8)
    toy.observation_spec = spec
    env = TransformedEnv(toy)
    front = RecastPolicy.from_preset("tiny", action_dim=3, cameras=("front",), image_size=(32, 32), proprio_dim=5,
                                     task_state_dim=4)
    with pytest.raises(ValueError, match=r"the policy reads cameras \['front'\], the env observes \['wrist'\]: "
                                         r"\['front'\] missing"):
        require_policy_observation_widths(env, front)
    small = RecastPolicy.from_preset("tiny", action_dim=3, cameras=("wrist",), image_size=(64, 64), proprio_dim=5,
                                     task_state_dim=4)
    with pytest.raises(ValueError, match=r"reads images of \[64, 64\] .* cameras give \{'wrist': \[32, 32\]\}; "
                                         r"expected the env config's camera_size: \[64, 64\]"):
        require_policy_observation_widths(env, small)
    fits = RecastPolicy.from_preset("tiny", action_dim=3, cameras=("wrist",), image_size=(32, 32), proprio_dim=5,
                                    task_state_dim=4)
    require_policy_observation_widths(env, fits)


@pytest.mark.slow
def test_make_env_refuses_a_policy_whose_camera_the_so101_env_lacks():
    from recast_rl.policy import RecastPolicy

    cfg = load_env_config("SO101ButtonSequence", {"obs_mode": "rgb"})
    policy = RecastPolicy.from_preset("tiny", action_dim=6, cameras=("front",), image_size=tuple(cfg.camera_size),
                                      proprio_dim=6, chunk_size=cfg.chunk_size)
    with pytest.raises(ValueError, match=r"reads cameras \['front'\], the env observes \['wrist'\]"):
        make_env(cfg, policy)
