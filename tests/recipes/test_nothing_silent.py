"""Nothing silent in the recipes: ``train`` refuses ``batch_size=0`` and ``val_batches=0`` up front, a
``recipe.window`` longer than any episode can be, and writes ``config.yaml`` and ``logs/`` only once every
check has passed; a NaN in the store stops it before anything is written. ``so101_rollout`` refuses a
checkpoint that does not fit the arm before the first trial, with nothing in ``out_dir=``; ``evaluate``
refuses a str where it expects a list. Each refusal
names the field, the value and the expected form, and leaves the output directory unwritten.

The store is synthetic (no simulator): state fields only, H=4, episodes of 20..28 frames, collected with
``max_episode_steps=40`` (its task info), so windows at stride H hold at most 7 positions (10 by the limit).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from recast_rl import keys
from recast_rl.data import DemoStore
from tests.support.recipes import run_recipe

H = 4
LIMIT_STEPS = 40
SCHEMA = {keys.PROPRIO: ((3,), torch.float32), keys.TASK_STATE: ((2,), torch.float32),
          keys.ACTION: ((2,), torch.float32)}
TINY = ["policy=tiny", "batch_size=2", "val_fraction=0.34", "schedule.warmup_steps=1", "progress=false",
        "log_every=1", "val_batches=1", "steps=2"]


@pytest.fixture(scope="module")
def state_store(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("silent") / "store"
    store = DemoStore.create(path, H, SCHEMA, capacity=256)
    for e, length in enumerate((20, 24, 28)):
        t = torch.arange(length, dtype=torch.float32) / length
        store.add_episode(
            TensorDict({keys.PROPRIO: torch.stack([t, -t, t * t], -1), keys.TASK_STATE: torch.stack([t, 1 - t], -1),
                        keys.ACTION: torch.stack([t, -t], -1)}, batch_size=[length]),
            task="A", instruction="press", seed=e, durable=False,
            task_info={"max_episode_steps": LIMIT_STEPS, "chunk_size": H},
        )
    store.close()
    return path


def _refused(store: Path, out: Path, overrides: list[str], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        run_recipe("train", [f"data={store}", f"out_dir={out}", *TINY, *overrides])
    assert not out.exists()  # no config.yaml, no logs/, no checkpoints/


@pytest.mark.parametrize(("overrides", "match"), [
    (["batch_size=0"], r"batch_size=0 is invalid: expected an int >= 1 \(windows per optimiser step\)"),
    (["val_batches=0"], r"val_batches=0 is invalid: expected an int >= 1 \(validation batches of batch_size "
                        r"windows; val_fraction=0 disables validation\)"),
    (["val_every=0"], r"val_every=0 is invalid: expected an int >= 1"),
    (["batch_size=-3"], r"batch_size=-3 is invalid"),
    (["optim.betas=0.9"], r"optim\.betas=0\.9 is invalid: expected a list of two floats in \[0, 1\), e\.g\. "
                          r"\[0\.9, 0\.95\]"),
    (["optim.betas='0.9, 0.95'"], r"optim\.betas='0\.9, 0\.95' is invalid: expected a list of two floats"),
    # -1 clipped to gradient ascent and 0 zeroed every gradient; both trained to the end
    (["optim.grad_clip=-1.0"], r"optim\.grad_clip=-1\.0 is invalid: expected a finite float > 0 .* or null"),
    (["optim.grad_clip=0"], r"optim\.grad_clip=0 is invalid: expected a finite float > 0"),
    (["optim.grad_clip=nan"], r"optim\.grad_clip=nan is invalid"),
    (["optim.lr=0"], r"optim\.lr=0 is invalid: expected a finite float in \(0, 1\] \(Adam's learning rate"),
    (["optim.weight_decay=-0.1"], r"optim\.weight_decay=-0\.1 is invalid: expected a finite float >= 0"),
    # known at start: refused before config.yaml and logs exist, not at the first evaluation
    (["eval.every=2", "eval.episodes=0", "env=ButtonSequence-T1"],
     r"eval\.episodes=0 is invalid: expected an int >= 1 \(episodes per task at each closed-loop evaluation\)"),
    (["eval.every=-1"], r"eval\.every=-1 is invalid: expected an int >= 0"),
], ids=["batch_size-0", "val_batches-0", "val_every-0", "batch_size-negative", "betas-float", "betas-str",
        "grad_clip-negative", "grad_clip-0", "grad_clip-nan", "lr-0", "weight_decay-negative", "eval-episodes-0",
        "eval-every-negative"])
def test_bad_train_numbers_are_refused_up_front(state_store, tmp_path, overrides, match):
    _refused(state_store, tmp_path / "run", overrides, match)


@pytest.mark.parametrize(("overrides", "match"), [
    # the memory recipe pads short episodes: T is bounded by the tasks' episode limit, (40 - 1) // 4 + 1 = 10
    (["recipe=memory", "recipe.window=500"],
     r"recipe\.window=500 is invalid: expected at most 10: the tasks' episode limit max_episode_steps=40 gives "
     r"10 positions at stride 4 \(the longest of the 2 episodes holds \d+ frames, \d positions at stride 4\); "
     r"a longer window is never filled"),
    # strict windows: only stored episodes that fit are sampled
    (["recipe=paper", "recipe.stride=null", "recipe.window=8"],
     r"recipe\.window=8 is invalid: expected at most \d: the longest of the 2 episodes holds \d+ frames"),
    (["recipe=paper", "recipe.window=30"], r"recipe\.window=30 is invalid: expected at most \d\d: .* at stride 1"),
], ids=["memory-500", "strict-8", "paper-30"])
def test_a_window_longer_than_any_episode_is_refused_at_start(state_store, tmp_path, overrides, match):
    _refused(state_store, tmp_path / "run", overrides, match)


def test_a_window_past_the_stored_episodes_but_within_the_limit_trains(state_store, tmp_path, capsys):
    out = tmp_path / "run"
    run_recipe("train", [f"data={state_store}", f"out_dir={out}", *TINY, "recipe=memory", "recipe.window=9"])
    # said at start (the recipe's logging.basicConfig writes to stderr), then padded
    assert "WARNING recipe.window=9: the longest of the 2 episodes" in capsys.readouterr().err
    assert (out / "config.yaml").is_file() and (out / "checkpoints" / "last").exists()


def test_a_nan_in_the_store_stops_train_before_anything_is_written(state_store, tmp_path):
    """the statistics refuse it, before config.yaml or logs/ exist."""
    from recast_rl.data.demo_store import StoreCorruptedError

    damaged = tmp_path / "store"
    shutil.copytree(state_store, damaged)
    DemoStore.open(damaged)._frames.get(keys.TASK_STATE)[3, 0] = float("nan")  # episode 0, frame 3
    out = tmp_path / "run"
    message = r"field task_state of .* holds 1 non-finite values in episode 0, the first at frame 3 \(row 3; e\.g\. nan"
    with pytest.raises(StoreCorruptedError, match=message):
        run_recipe("train", [f"data={damaged}", f"out_dir={out}", *TINY, "val_fraction=0"])
    assert not out.exists()


# --- so101_rollout checks the checkpoint against the arm before the first trial -----------------------
def test_so101_rollout_refuses_a_checkpoint_that_does_not_fit_the_arm_before_the_first_trial(tmp_path):
    """A checkpoint trained on padded observations (task_state width 32) used to fail 30 s into the first
    trial and leave trials.csv, so the rerun was refused. Now: refused when the env is built, nothing in out_dir=."""
    from recast_rl.checkpoint import load_policy, save_checkpoint
    from recast_rl.evaluation.trials import TrialLog
    from recast_rl.policy import RecastPolicy
    from tests.support.so101 import STATE_ONLY, rollout_config, rollout_recipe, save_tiny_checkpoint

    fitting = load_policy(save_tiny_checkpoint(tmp_path / "fits" / "ckpt", STATE_ONLY))
    encoder = fitting.encoder.config
    assert encoder.task_state_dim < 32
    padded = RecastPolicy.from_preset("tiny", "shared", action_dim=fitting.config.expert.action_dim,
                                      proprio_dim=encoder.proprio_dim, task_state_dim=32,
                                      chunk_size=fitting.config.expert.chunk_size)
    checkpoint = save_checkpoint(tmp_path / "padded" / "ckpt", policy=padded, ema_policy=padded, step=0)
    policy = load_policy(checkpoint)
    cfg = rollout_config(tmp_path, checkpoint, STATE_ONLY)  # the arm's own widths: no pad_to
    with pytest.raises(ValueError, match=r"checkpoint='.*ckpt' does not fit this arm: the policy expects task_state of "
                                         r"width 32, the env observes width \d+; set the env config's pad_to: "
                                         r"\{task_state: 32\}"):
        rollout_recipe().run_trials(cfg, policy)
    assert not (tmp_path / "out").exists()  # no trials.csv: the rerun with a fitting env is not refused
    log = TrialLog(tmp_path / "out")  # the log itself writes nothing until its first record
    assert not (tmp_path / "out").exists() and log.csv.name == "trials.csv"


# --- a str where evaluate.py expects a list -------------------------------------
@pytest.mark.parametrize(("overrides", "message"), [
    (["envs=[PushCube]", "+policies.base=runs/x/checkpoints/best"],
     r"policies\.base='runs/x/checkpoints/best' is invalid: expected a list, not a str, e\.g\. "
     r"'\+policies\.base=\[runs/x/checkpoints/best\]'"),
    (["envs=[PushCube]", "+policies.base=[ckpt]", "conditions=full"],
     r"conditions='full' is invalid: expected a list, not a str, e\.g\. \[full, reset_each_call\]"),
], ids=["policies", "conditions"])
def test_evaluate_refuses_a_str_where_a_list_is_expected(tmp_path, overrides, message, monkeypatch):
    """A str checkpoint path became one checkpoint per character; a str condition list, one per letter."""
    from recast_rl.evaluation import suite
    from tests.support.recipes import compose_recipe, load_recipe

    monkeypatch.setattr(suite, "load_policy", lambda *a, **k: pytest.fail("a checkpoint was loaded"))
    cfg = compose_recipe("evaluate", [f"out_dir={tmp_path / 'eval'}", *overrides])
    recipe = load_recipe("evaluate")
    with pytest.raises(ValueError, match=message):
        recipe.run(cfg, "python recipes/evaluate.py")
    assert not (tmp_path / "eval").exists()





# --- the env's observations against the store's; evaluate's probe and a run directory --------------------
def test_an_env_whose_observations_differ_from_the_store_is_refused_at_start(tmp_path):
    """``env=PushCube env.obs_mode=rgb`` on a state store with eval.every=0 trained a state policy silently."""
    path = tmp_path / "store"
    with DemoStore.create(path, H, SCHEMA, capacity=256) as store:
        for e in range(3):
            t = torch.arange(20, dtype=torch.float32) / 20
            store.add_episode(TensorDict({keys.PROPRIO: torch.stack([t, -t, t], -1),
                                          keys.TASK_STATE: torch.stack([t, t], -1),
                                          keys.ACTION: torch.stack([t, -t], -1)}, batch_size=[20]),
                              task="PushCube", instruction="push", seed=e, durable=False,
                              task_info={"max_episode_steps": LIMIT_STEPS, "chunk_size": H})
    _refused(path, tmp_path / "run", ["env=PushCube", "env.obs_mode=rgb", "env.chunk_size=4", "eval.every=0"],
             r"env\.obs_mode='rgb' is invalid: expected 'state' or 'rgb\+state': the demo store .* holds no images "
             r"and a task_state \(the policy is sized from it")


def test_evaluate_probe_with_one_episode_is_refused_before_any_rollout(tmp_path, monkeypatch):
    """It failed after every rollout ("at least 2 episodes to split") and wrote no results."""
    from recast_rl.evaluation import suite
    from tests.support.recipes import compose_recipe, load_recipe

    monkeypatch.setattr(suite, "load_policy", lambda *a, **k: pytest.fail("a checkpoint was loaded"))
    recipe = load_recipe("evaluate")
    for overrides, message in [
        (["envs=[ButtonSequence-T1]", "episodes=1"],
         r"episodes=1 is invalid: expected an int >= 2 with probe=true: the probe splits the 'full' episodes of "
         r"\['ButtonSequence-T1'\]"),
        (["envs=[PushCube]", "episodes=4"], r"probe=True is invalid: expected false with envs \['PushCube'\]: the "
                                            r"probe reads the task progress"),
    ]:
        cfg = compose_recipe("evaluate", [f"out_dir={tmp_path / 'eval'}", "+policies.a=[ckpt]", "probe=true",
                                          *overrides])
        with pytest.raises(ValueError, match=message):
            recipe.run(cfg, "python recipes/evaluate.py")
    assert not (tmp_path / "eval").exists()
