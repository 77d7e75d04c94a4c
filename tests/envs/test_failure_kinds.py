"""The button tasks' evaluation entries through the TorchRL env (real simulator): the failure kinds
``("eval", "wrong_press" / "extra_press")`` and the progress count ``("eval", "progress")`` int64, via
ManiSkillEnv (one action per step) and make_env (chunks of H, ParallelEnv too). The arm is driven
from the observation only (TCP position from ``proprio``, button xy from ``task_state``)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from recast_rl import keys
from recast_rl.envs.config import load_env_config
from recast_rl.envs.experts.base import EE_DELTA_LIMIT, GRIPPER_CLOSED, move_toward
from recast_rl.envs.factory import make_env
from recast_rl.envs.maniskill import ManiSkillEnv
from tests.envs.tasks.conftest import ABOVE_TCP_Z, DOWN_TCP_Z

ORANGE, BLUE = 0, 1  # button indices: the order of the default colours (orange, blue)
CHUNK_GAIN = 2.0  # a chunk of H equal actions covers about this multiple of the distance per call (measured)
PROGRESS, WRONG, EXTRA, FAIL = (keys.eval_info_key(k) for k in ("progress", "wrong_press", "extra_press", "fail"))


def target_of(td: TensorDictBase, button: torch.Tensor, z: float) -> torch.Tensor:
    """xyz ``[*B, 3]`` above (or in) button ``button`` ``[*B]``, its xy read from ``task_state``."""
    xy = td.get(keys.TASK_STATE)[..., :4].unflatten(-1, (2, 2))  # [*B, N=2, 2]
    xy = xy.gather(-2, button[..., None, None].expand(*button.shape, 1, 2)).squeeze(-2)  # [*B, 2]
    return torch.cat([xy, torch.full((*xy.shape[:-1], 1), z)], -1)


def with_gripper(delta: torch.Tensor) -> torch.Tensor:
    return torch.cat([delta, torch.full((*delta.shape[:-1], 1), GRIPPER_CLOSED)], -1)


def drive(
    env: EnvBase, td: TensorDictBase, button: torch.Tensor, z: float, calls: int, chunk: int | None = None
) -> TensorDictBase:
    """``calls`` env calls toward ``button`` at height ``z`` (``chunk``: H actions per call, None: one);
    stops early when every env is done. Returns the root td of the last call (with "next")."""
    for i in range(calls):
        if i:
            td = step_mdp(td)
        tcp = td.get(keys.PROPRIO)[..., -3:]  # [*B, 3]
        target = target_of(td, button, z)
        if chunk is None:  # one action per step: a closed-loop servo
            action = with_gripper(move_toward(tcp, target, 1.5))  # [*B, 4]
        else:  # H equal actions per call, re-aimed every call
            delta = (CHUNK_GAIN * (target - tcp) / (chunk * EE_DELTA_LIMIT)).clamp(-1, 1)
            action = with_gripper(delta).unsqueeze(-2).expand(*delta.shape[:-1], chunk, 4).clone()  # [*B, H, 4]
        td.set(keys.ACTION, action)
        td = env.step(td)
        if td.get(("next", keys.DONE)).all():
            break
    return td


def press(
    env: EnvBase, td: TensorDictBase, button: torch.Tensor, calls: tuple[int, int, int], chunk: int | None = None
) -> TensorDictBase:
    """Above the button, down past the press threshold, back up (``calls`` per phase)."""
    td = drive(env, td, button, ABOVE_TCP_Z, calls[0], chunk)
    td = drive(env, step_mdp(td), button, DOWN_TCP_Z, calls[1], chunk)
    return drive(env, step_mdp(td), button, ABOVE_TCP_Z, calls[2], chunk)


def test_extra_press_and_progress_through_maniskill_env():
    env = ManiSkillEnv("ButtonSequence-v1", task_kwargs={"sequence": ["orange"]})
    try:
        assert env.eval_flags == ("extra_press", "fail", "wrong_press")
        assert env.eval_integers == ("progress",)
        spec = env.observation_spec[keys.EVAL_INFO]
        assert spec[PROGRESS[1]].dtype == torch.int64 and spec[PROGRESS[1]].shape == (1,)
        assert spec[WRONG[1]].dtype == torch.bool
        td = env.reset()
        assert td.get(PROGRESS).dtype == torch.int64 and td.get(PROGRESS).tolist() == [0]
        assert spec.is_in(td.get(keys.EVAL_INFO))
        orange = torch.tensor(ORANGE)
        td = press(env, td, orange, calls=(15, 8, 8))
        nxt = td.get("next")
        assert nxt.get(PROGRESS).tolist() == [1] and not nxt.get(FAIL).item() and not nxt.get(keys.DONE).item()
        # press again before the 2-call hold ends: a press after the complete program
        td = drive(env, step_mdp(td), orange, DOWN_TCP_Z, 8)
        nxt = td.get("next")
        assert nxt.get(EXTRA).item() and nxt.get(FAIL).item() and not nxt.get(WRONG).item()
        assert nxt.get(keys.TERMINATED).item() and not nxt.get(keys.SUCCESS).item()
        assert nxt.get(PROGRESS).tolist() == [1]
        assert spec.is_in(nxt.get(keys.EVAL_INFO))
        td = env.reset()  # latched flags end with the episode
        assert td.get(PROGRESS).tolist() == [0] and not td.get(EXTRA).item() and not td.get(FAIL).item()
    finally:
        env.close()


def test_progress_then_wrong_press_through_make_env():
    cfg = load_env_config("ButtonSequence-T1", overrides={"obs_mode": "state"})  # orange, blue, blue
    env = make_env(cfg)
    try:
        assert env.observation_spec[PROGRESS].dtype == torch.int64
        env.set_seed(0)
        td = env.reset()
        assert td.get(PROGRESS).tolist() == [0]
        orange = torch.tensor(ORANGE)
        td = press(env, td, orange, calls=(3, 3, 1), chunk=cfg.chunk_size)
        nxt = td.get("next")
        assert nxt.get(PROGRESS).tolist() == [1] and not nxt.get(FAIL).item() and not nxt.get(keys.DONE).item()
        td = drive(env, step_mdp(td), orange, DOWN_TCP_Z, 3, chunk=cfg.chunk_size)
        nxt = td.get("next")
        assert nxt.get(WRONG).item() and nxt.get(FAIL).item() and not nxt.get(EXTRA).item()  # blue was next
        assert nxt.get(keys.TERMINATED).item() and nxt.get(PROGRESS).tolist() == [1]
    finally:
        env.close()


@pytest.mark.slow
def test_progress_entry_through_parallel_env():
    cfg = load_env_config("ButtonSequence-T1", overrides={"obs_mode": "state"})
    env = make_env(cfg, num_workers=2)
    try:
        spec = env.observation_spec[PROGRESS]
        assert spec.dtype == torch.int64 and spec.shape == (2, 1)
        env.set_seed(0)
        td = env.reset()
        assert td.get(PROGRESS).tolist() == [[0], [0]]
        td = press(env, td, torch.tensor([ORANGE, BLUE]), calls=(3, 3, 1), chunk=cfg.chunk_size)  # 0 right, 1 wrong
        nxt = td.get("next")
        assert nxt.get(PROGRESS).tolist() == [[1], [0]]
        assert nxt.get(WRONG).squeeze(-1).tolist() == [False, True]
        assert nxt.get(FAIL).squeeze(-1).tolist() == [False, True]
        assert nxt.get(keys.DONE).squeeze(-1).tolist() == [False, True]
    finally:
        env.close()


def test_markov_task_has_no_integer_entries():
    env = ManiSkillEnv("PushCube-v1")
    try:
        assert env.eval_integers == () and env.eval_flags == ()
        assert keys.EVAL_INFO not in env.observation_spec
        assert keys.EVAL_INFO not in env.reset()
    finally:
        env.close()
