"""collect_demos: the library loop in-process (fast) and the Hydra recipe as a subprocess (slow)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from recast_rl import keys
from recast_rl.collection.demos import collect_demos
from recast_rl.data import DemoStore
from recast_rl.envs.config import EnvConfig, load_env_config
from recast_rl.envs.factory import make_base_env
from recast_rl.envs.so101.env import SO101Env
from recast_rl.envs.so101.joints import JointTable
from tests.support.recipes import run_recipe

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "collect_demos.py"
# short, state-only episodes (~30 env steps): one press of the orange button
ONE_PRESS = {"obs_mode": "state", "task_kwargs": {"chunk_size": 8, "sequence": ["orange"]}}


def one_press(name="ButtonSequence", **extra):
    return load_env_config(name, {**ONE_PRESS, **extra})


class Interrupt(Exception):
    pass


def test_collect_then_resume_after_an_interruption(tmp_path):
    out = tmp_path / "store"
    cfg = one_press()

    def stop_after_two(env, committed, target, stats):
        if committed == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        collect_demos(out, [cfg], 4, durable=False, progress=stop_after_two)
    store = DemoStore.open(out, chunk_size=8)
    assert store.num_episodes == 2
    before = store.frames().clone()
    (stats,) = collect_demos(out, [cfg], 4, durable=False)
    assert stats.committed == 2
    store = DemoStore.open(out, chunk_size=8)
    assert store.num_episodes == 4
    assert (store.frames()[: before.shape[0]] == before).all(), "finished episodes changed on resume"
    (task,) = store.tasks
    assert task.name == "ButtonSequence" and task.num_episodes == 4 and task.next_seed == 4
    assert task.info["task_id"] == "ButtonSequence-v1" and task.info["obs_mode"] == "state"
    ep = store.episode(3)
    assert ep[keys.INSTRUCTION] == "press orange once"
    assert ep[keys.IS_INIT][:, 0].tolist() == [True] + [False] * (ep.shape[0] - 1)
    assert ep[keys.ACTION].shape == (ep.shape[0], 4) and ep[keys.PROPRIO].shape[0] == ep.shape[0]
    assert keys.IMAGES not in ep  # obs_mode=state: nothing rendered, nothing stored
    assert all(e.success for e in store.episodes())
    # a rerun with the target reached collects nothing
    assert collect_demos(out, [cfg], 4, durable=False)[0].committed == 0


def test_resume_with_another_config_is_refused(tmp_path):
    collect_demos(tmp_path / "s", [one_press()], 1, durable=False)
    with pytest.raises(ValueError, match="max_episode_steps"):
        collect_demos(tmp_path / "s", [one_press(max_episode_steps=150)], 2, durable=False)


def test_resume_with_the_other_chunk_execution_continues_the_store(tmp_path):
    """How a policy call's actions run (chunk_execution) changes nothing a collection stores: a store
    collected under one resumes under the other, and its record does not name the field (stores made
    before the field existed resume too)."""
    collect_demos(tmp_path / "s", [one_press()], 1, durable=False)
    (stats,) = collect_demos(tmp_path / "s", [one_press(chunk_execution="env")], 2, durable=False)
    (task,) = DemoStore.open(tmp_path / "s").tasks
    assert stats.committed == 1 and task.num_episodes == 2 and "chunk_execution" not in task.info


def test_failures_are_dropped_unless_kept(tmp_path):
    too_short = one_press(max_episode_steps=4)  # the expert cannot press in 4 steps
    with pytest.raises(RuntimeError, match="2 attempts gave 0 stored episodes"):
        collect_demos(tmp_path / "a", [too_short], 1, max_attempts=2, durable=False)
    # nothing stored, no empty store created: the directory holds only the writer lock (kept: deleting a lock
    # file another process may be waiting on would let two writers in)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [".lock"]
    (stats,) = collect_demos(tmp_path / "b", [too_short], 2, keep_failures=True, durable=False)
    store = DemoStore.open(tmp_path / "b")
    assert stats.successes == 0 and [(e.length, e.success) for e in store.episodes()] == [(4, False)] * 2


def test_recipe_puts_several_envs_in_one_store(tmp_path):
    run_recipe("collect_demos", [
        "envs=[ButtonSequence,ButtonCount]",
        "episodes=1",
        f"out_dir={tmp_path / 'multi'}",
        "obs_mode=state",
        *(f"{o}envs.{name}.{field}" for name in ("ButtonSequence", "ButtonCount") for o, field in (
            ("~", "task_kwargs"), ("+", "task_kwargs={chunk_size: 8}"), ("++", "max_episode_steps=192"))),
        "seed=3",
    ])
    store = DemoStore.open(tmp_path / "multi", chunk_size=8)
    assert [t.name for t in store.tasks] == ["ButtonSequence", "ButtonCount"]
    assert [e.task_id for e in store.episodes()] == [0, 1]
    texts = [store.episode(i)[keys.INSTRUCTION] for i in range(2)]
    assert texts[0].startswith("press") and texts[1].startswith("press") and texts[0] != texts[1]
    window = store.window_sampler(2, 16, stride=8).sample()
    assert torch.equal(window[keys.TASK_ID][:, 0], window[keys.EPISODE][:, 0])  # task i <-> episode i here


def test_so101_recipe_collects_through_so101env_in_lerobot_units(tmp_path):
    """env=SO101ButtonSequence stores what SO101Env (and the real arm) speak: 6 joints, degrees and
    a 0-100 gripper; replaying a stored episode's actions on SO101Env reproduces its frames."""
    run_recipe("collect_demos", [
        "env=SO101ButtonSequence",
        "episodes=1",
        f"out_dir={tmp_path / 'so101'}",
        "obs_mode=state",
        "~env.task_kwargs", "+env.task_kwargs={chunk_size: 8, sequence: [orange]}",  # one press: ~40 steps
    ])
    store = DemoStore.open(tmp_path / "so101", chunk_size=8)
    (task,) = store.tasks
    assert task.num_episodes == 1 and task.next_seed == 1  # seed 0 succeeded
    assert task.info["backend"] == "so101_sim"
    ep = store.episode(0)
    table = JointTable.for_arms()
    proprio, action = ep[keys.PROPRIO], ep[keys.ACTION]  # [T, 6] each
    assert proprio.shape[1:] == action.shape[1:] == (6,) and bool(ep[keys.EPISODE_SUCCESS].all())
    lower = torch.as_tensor(table.lower, dtype=torch.float32)  # [6] degrees, gripper 0
    upper = torch.as_tensor(table.upper, dtype=torch.float32)  # [6] degrees, gripper 100
    assert bool(((action >= lower) & (action <= upper)).all())
    assert bool(((proprio >= lower - 1) & (proprio <= upper + 1)).all())
    assert proprio[:, 1].abs().max() > 30.0  # shoulder_lift in degrees (radians stay below pi)
    torch.testing.assert_close(action[:, 5], torch.zeros(len(action)), atol=1e-3, rtol=0)  # jaws closed: 0 of 0-100

    collected_with = EnvConfig.from_dict({k: v for k, v in task.info.items() if k != "pad_to"})
    env = make_base_env(collected_with)
    try:
        assert isinstance(env, SO101Env)
        env.set_seed(0)
        td = env.reset()
        assert torch.equal(td[keys.PROPRIO], proprio[0])  # the stored first frame is SO101Env's reset, same seed
        assert torch.equal(td[keys.TASK_STATE], ep[keys.TASK_STATE][0])
        for t in range(len(action)):
            assert torch.equal(td[keys.PROPRIO], proprio[t]), t
            td = env.step(td.set(keys.ACTION, action[t]))["next"]
        assert td[keys.SUCCESS].item()
    finally:
        env.close()


def _run_recipe(out: Path, episodes: int, **popen) -> subprocess.Popen:
    args = [
        sys.executable,
        str(RECIPE),
        "env=ButtonSequence",
        f"episodes={episodes}",
        f"out_dir={out}",
        "obs_mode=state",
        "~env.task_kwargs",
        "+env.task_kwargs={chunk_size: 8, sequence: [orange]}",
    ]
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)


@pytest.mark.slow
def test_recipe_resumes_after_being_killed(tmp_path):
    out = tmp_path / "store"
    proc = _run_recipe(out, 40)
    deadline = time.monotonic() + 240
    committed = 0
    while committed < 3:  # wait until a few episodes are committed, then kill mid-collection
        assert proc.poll() is None, proc.stdout.read()
        assert time.monotonic() < deadline, "collection did not start in time"
        time.sleep(0.2)
        meta = out / "metadata.json"
        committed = json.loads(meta.read_text())["num_episodes"] if meta.exists() else 0
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = DemoStore.open(out)  # verifies bookkeeping columns of the committed rows
    killed_at = store.num_episodes
    assert 3 <= killed_at < 40
    before = store.frames().clone()
    proc = _run_recipe(out, killed_at + 3)
    log, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, log
    store = DemoStore.open(out)
    assert store.num_episodes == killed_at + 3
    assert (store.frames()[: before.shape[0]] == before).all()
    assert store.tasks[0].next_seed == killed_at + 3
