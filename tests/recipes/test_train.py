"""Training (``recast_rl.train.run_training`` through recipes/train.py) on real ButtonSequence/ButtonCount demos:
smoke run, config errors, the memory recipe, the pieces it composes (schedule, RNG capture, run-dir pointers,
curves), and in the slow stage: SIGKILL + resume reproduces the uninterrupted losses, torchrun with gloo, DDP
gradient averaging."""

from __future__ import annotations

import copy
import csv
import hashlib
import json
import os
import socket
import subprocess
import sys
import types
from pathlib import Path

import pytest
import torch

from recast_rl import keys
from recast_rl.checkpoint import load_policy, read_checkpoint_metadata
from recast_rl.data import DemoStore, normalization_stats
from recast_rl.model.normalizer import MIN_STD
from recast_rl.train.curves import LossHistory
from recast_rl.train.optim import WarmupCosine
from recast_rl.train.rng import capture_rng, restore_rng
from recast_rl.train.run_dir import RunDir
from tests.support.recipes import kill_at_first_checkpoint, load_recipe, run_recipe

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "train.py"
SHORT = {"obs_mode": "state", "max_episode_steps": 192}
TINY = ["policy=tiny", "batch_size=2", "val_fraction=0.34", "schedule.warmup_steps=1", "progress=false",
        "log_every=1", "val_batches=1"]


@pytest.fixture(scope="session")
def button_store(tmp_path_factory) -> Path:
    """Two tasks in one store (state obs, H=8): 4 one-press ButtonSequence and 3 one-press ButtonCount demos."""
    from recast_rl.collection.demos import collect_demos  # here: DDP workers import this module without the sim
    from recast_rl.envs.config import load_env_config

    path = tmp_path_factory.mktemp("train") / "store"
    sequence = load_env_config("ButtonSequence", {**SHORT, "task_kwargs": {"chunk_size": 8, "sequence": ["orange"]}})
    count = load_env_config("ButtonCount", {**SHORT, "task_kwargs": {"chunk_size": 8, "counts": [1]}})
    collect_demos(path, [sequence], 4, durable=False)
    collect_demos(path, [count], 3, durable=False)
    return path


def _run(overrides: list[str]) -> None:
    run_recipe("train", overrides)


def _losses(run_dir: Path) -> dict[int, list[float]]:
    """Every logged train loss per step, in log order (a resumed run logs some steps twice)."""
    out: dict[int, list[float]] = {}
    with open(run_dir / "logs" / "train" / "scalars" / "train" / "loss.csv") as f:
        for step, value in csv.reader(f):
            out.setdefault(int(step), []).append(float(value))
    return out


def test_smoke_run_writes_a_loadable_checkpoint(button_store, tmp_path):
    out = tmp_path / "run"
    _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=4", "val_every=2", "checkpoint_every=2",
          "tasks={ButtonSequence: press, ButtonCount: count}"])
    run = RunDir(out)
    meta = read_checkpoint_metadata(run.last)
    assert meta["step"] == 4 and run.last.resolve().name == "step_0000004"
    assert sorted(p.name for p in run.checkpoints.iterdir()) == ["best", "last", "step_0000004"] or \
        sorted(p.name for p in run.checkpoints.iterdir()) == ["best", "last", "step_0000002", "step_0000004"]
    assert meta["extra"]["tasks"] == {"ButtonSequence": {"task_id": 0, "group": "press"},
                                      "ButtonCount": {"task_id": 1, "group": "count"}}
    digest = hashlib.sha256((button_store / "metadata.json").read_bytes()).hexdigest()
    assert meta["extra"]["store"]["metadata_sha256"] == digest
    assert meta["train_config"]["recipe"] == {"name": "paper", "window": 4, "stride": 1, "anchor": "random",
                                              "strict_length": True, "replicas": 4, "write_source": "noised",
                                              "burn_in": 0, "write_repeats": 1, "next_press_weight": 0.0}
    # one loss per step logged; validation at steps 2 and 4; the PNG exists
    assert {s: len(v) for s, v in _losses(out).items()} == {1: 1, 2: 1, 3: 1, 4: 1}
    history = LossHistory.load(out)
    assert [s for s, _ in history.val] == [2, 4] and (out / "curves.png").stat().st_size > 10_000

    # the policy: sized from the store, normaliser = train-split statistics, acts on a store frame
    policy = load_policy(run.last)
    store = DemoStore.open(button_store)
    split = store.split_episodes(0.34, 0)
    stats = normalization_stats(store, ["proprio", "action"], episodes=split.train)
    assert torch.equal(policy.normalizer.proprio_mean, stats["proprio", "mean"])
    assert torch.equal(policy.normalizer.action_std, stats["action", "std"].clamp(min=MIN_STD))
    frame = store.episode(int(split.val[0]))[0]
    action = policy.act({keys.PROPRIO: frame[keys.PROPRIO], keys.TASK_STATE: frame[keys.TASK_STATE],
                         keys.INSTRUCTION: frame[keys.INSTRUCTION]})
    assert action.shape == (8, 4) and torch.isfinite(action).all()
    raw = load_policy(run.last, use_ema=False)
    assert not torch.equal(raw.expert.slots, policy.expert.slots)  # EMA weights differ from the raw ones

    with pytest.raises(FileExistsError, match="already holds a run"):
        _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=4"])
    with pytest.raises(ValueError, match=r"resume=true with another config.*batch_size: saved 2, now 3"):
        _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=4", "batch_size=3", "resume=true"])

    figure = load_recipe("plot_runs").main([str(out), str(out), "--out", str(tmp_path / "both.png")])
    assert figure.stat().st_size > 10_000
    with pytest.raises(ValueError, match=r"eval\.every > 0"):  # this run recorded no closed-loop success
        load_recipe("plot_runs").main([str(out), "--success", "--out", str(tmp_path / "success.png")])


@pytest.mark.parametrize(
    ("overrides", "error", "match"),
    [
        (["chunk_size=4"], ValueError, r"chunk_size=4 differs from the demo store's H=8"),
        (["tasks={PickCube: a}"], ValueError, r"tasks \['PickCube'\] are not in the demo store"),
        (["env=PushCube"], ValueError, r"tasks \['PushCube'\] are not in the demo store"),
        (["resume=true"], FileNotFoundError, "nothing to resume"),
        (["precision=fp16"], ValueError, "precision='fp16' is invalid"),
        (["logger=mlflow"], ValueError, "logger='mlflow' is invalid"),
        (["compile_step=yes"], ValueError, "compile_step='yes' is invalid: expected true or false"),
        (["compile_step=true", "memory_schedule.inner_lr_warmup_steps=5"], ValueError,
         r"compile_step=true with memory_schedule\.inner_lr_warmup_steps=5: expected 0"),
    ],
)
def test_bad_configs_are_refused_before_training(button_store, tmp_path, overrides, error, match):
    with pytest.raises(error, match=match):
        _run([f"data={button_store}", f"out_dir={tmp_path / 'run'}", *TINY, "steps=2", *overrides])
    assert not (tmp_path / "run").exists()  # no config.yaml or logs/ either


def test_memory_recipe_trains_the_layer_local_control_from_episode_starts(button_store, tmp_path):
    out = tmp_path / "run"
    _run([f"data={button_store}", f"out_dir={out}", *TINY, "recipe=memory", "recipe.window=6", "memory=layer_local",
          "steps=2", "val_every=2", "env=ButtonSequence"])
    meta = read_checkpoint_metadata(RunDir(out).last)
    assert meta["policy_config"]["memory_kind"] == "layer_local"
    assert meta["extra"]["tasks"] == {"ButtonSequence": {"task_id": 0, "group": "ButtonSequence"}}
    recipe = meta["train_config"]["recipe"]
    assert (recipe["window"], recipe["stride"], recipe["anchor"], recipe["write_source"], recipe["replicas"]) == (
        6, None, "start", "generated", 2)
    assert load_policy(RunDir(out).last).config.memory_kind == "layer_local"
    history = LossHistory.load(out)
    assert len(history.train) == 2 and all(v > 0 for _, v in history.train + history.val)


def test_warmup_cosine_schedule():
    f = WarmupCosine(warmup=4, total=14, min_ratio=0.1)
    assert [f(s) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    assert f(9) == pytest.approx(0.55) and f(14) == pytest.approx(0.1) and f(100) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="steps=4 is invalid"):
        WarmupCosine(warmup=4, total=4, min_ratio=0.1)


def test_the_recipe_spec_makes_every_window_buffer_and_loss_from_the_recipe(monkeypatch):
    """``RecipeSpec``: ``recipe`` + ``batch_size`` resolved once (stride null -> H), every window buffer and
    loss of the run made from it (no store: ``window_data`` is recorded, not run)."""
    from dataclasses import FrozenInstanceError

    from recast_rl.benchmarks.recall_data import ACTION_DIM, TASK_STATE_DIM
    from recast_rl.policy import RecastPolicy
    from recast_rl.train import spec as train_spec
    from tests.support.recipes import compose_recipe

    paper = train_spec.RecipeSpec.from_config(compose_recipe("train", ["data=x", "out_dir=y", "batch_size=3"]),
                                         chunk_size=8)
    assert paper == train_spec.RecipeSpec(window=4, batch_size=3, stride=1, anchor="random", strict_length=True,
                                     replicas=4, write_source="noised", burn_in=0, write_repeats=1)
    memory = train_spec.RecipeSpec.from_config(compose_recipe("train", ["data=x", "out_dir=y", "recipe=memory"]),
                                          chunk_size=8)
    assert (memory.window, memory.batch_size, memory.stride, memory.anchor, memory.strict_length) == (
        16, 8, 8, "start", False)  # stride: null -> the policy's H
    with pytest.raises(FrozenInstanceError):
        memory.window = 2

    calls = []
    monkeypatch.setattr(train_spec, "window_data", lambda store, policy, **kwargs: calls.append(kwargs))
    episodes, generator = torch.tensor([0, 2]), torch.Generator()
    memory.windows("store", "policy", episodes, generator)
    memory.windows("store", "policy", episodes, generator, window=6, balance_by={0: "a"})
    shared = {"batch_size": 8, "stride": 8, "anchor": "start", "strict_length": False, "episodes": episodes,
              "generator": generator, "labels": []}
    assert calls == [{"window": 16, **shared, "balance_by": None}, {"window": 6, **shared, "balance_by": {0: "a"}}]

    policy = RecastPolicy.from_preset("tiny", "none", action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM)
    loss = memory.loss(policy, generator, training=False)
    assert (loss.replicas, loss.write_source, loss.burn_in, loss.generator) == (2, "generated", 0, generator)
    repeated = train_spec.RecipeSpec.from_config(
        compose_recipe("train", ["data=x", "out_dir=y", "recipe.write_repeats=4"]), chunk_size=8)
    assert repeated.loss(policy, generator, training=True).write_repeats == 4  # the optimised loss only:
    assert repeated.loss(policy, generator, training=False).write_repeats == 1  # validation: one write a call
    # the next-press loss: its labels from the store's instructions, the progress added to every window buffer
    store = types.SimpleNamespace(instructions=["press orange once, then blue twice", "push the cube"])
    pressing = train_spec.RecipeSpec.from_config(
        compose_recipe("train", ["data=x", "out_dir=y", "recipe=memory", "recipe.next_press_weight=0.5"]),
        chunk_size=8, store=store)
    assert pressing.next_press_table.tolist() == [[0, 1, 1, 3, 3], [-100] * 5]
    pressing.windows("store", "policy", episodes, generator)
    assert calls[-1]["labels"] == [("eval", "progress")]
    headed = RecastPolicy.from_preset("tiny", "shared", action_dim=ACTION_DIM, task_state_dim=TASK_STATE_DIM,
                                      next_press_classes=4)
    assert pressing.loss(headed, generator, training=False).next_press_weight == 0.5  # validation measures it too


def test_rng_capture_restores_every_generator():
    import random

    import numpy as np

    gens = {"data": torch.Generator().manual_seed(1)}
    state = capture_rng(gens)

    def draw():
        return (torch.randint(1000, (3,), generator=gens["data"]).tolist(), torch.rand(2).tolist(),
                random.random(), float(np.random.rand()))

    first = draw()
    restore_rng(state, gens)
    assert draw() == first
    with pytest.raises(KeyError, match="lacks generators"):
        restore_rng(state, {"noise": torch.Generator()})


def test_run_dir_pointers_move_atomically_and_prune(tmp_path):
    run = RunDir(tmp_path)
    for step in (1, 2, 3):
        run.step_path(step).mkdir(parents=True)
    run.point("best", run.step_path(1))
    run.point("last", run.step_path(3))
    run.prune()
    assert sorted(p.name for p in run.checkpoints.iterdir()) == ["best", "last", "step_0000001", "step_0000003"]
    run.point("best", run.step_path(3))
    run.prune()
    assert sorted(p.name for p in run.checkpoints.iterdir()) == ["best", "last", "step_0000003"]
    assert run.best.resolve() == run.last.resolve() == run.step_path(3).resolve()


# --- slow: subprocesses ------------------------------------------------------------------------------
def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


def _recipe_args(store: Path, out: Path, *extra: str) -> list[str]:
    return [f"data={store}", f"out_dir={out}", *TINY, "steps=16", "checkpoint_every=4", "val_every=4", *extra]


@pytest.mark.slow
def test_resume_after_sigkill_reproduces_the_uninterrupted_losses(button_store, tmp_path):
    full, killed = tmp_path / "full", tmp_path / "killed"
    done = subprocess.run([sys.executable, str(RECIPE), *_recipe_args(button_store, full)], cwd=ROOT, env=_env(),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]

    killed_at = kill_at_first_checkpoint([sys.executable, str(RECIPE), *_recipe_args(button_store, killed)], killed,
                                         cwd=ROOT, env=_env())
    assert killed_at < 16, "the run finished before it was killed"

    resumed = subprocess.run([sys.executable, str(RECIPE), *_recipe_args(button_store, killed), "resume=true"],
                             cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"resumed step_{killed_at:07d}" in resumed.stderr

    reference, logged = _losses(full), _losses(killed)
    assert sorted(logged) == sorted(reference) == list(range(1, 17))
    for step, values in logged.items():  # steps logged before the kill and again after resuming agree too
        assert values == [reference[step][0]] * len(values), f"step {step}: {values} vs {reference[step]}"
    assert LossHistory.load(killed).to_dict() == LossHistory.load(full).to_dict()
    a, b = load_policy(full / "checkpoints" / "last"), load_policy(killed / "checkpoints" / "last")
    for (name, x), y in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(x, y), name


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_torchrun_two_ranks_stay_identical_and_write_one_checkpoint(button_store, tmp_path):
    out = tmp_path / "ddp"
    args = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={_free_port()}",
            str(RECIPE), f"data={button_store}", f"out_dir={out}", *TINY, "steps=4", "checkpoint_every=2",
            "val_every=4"]
    done = subprocess.run(args, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stderr.count("saved checkpoint") == 2  # steps 2 and 4, by rank 0 only
    run = RunDir(out)
    assert sorted(p.name for p in run.checkpoints.iterdir()) == ["best", "last", "step_0000004"]
    meta = read_checkpoint_metadata(run.last)
    digests = meta["extra"]["rank_param_sha256"]
    assert len(digests) == 2 and digests[0] == digests[1]
    assert meta["extra"]["rng_ranks"] == 2
    assert load_policy(run.last).act({keys.PROPRIO: torch.zeros(meta["encoder"]["config"]["proprio_dim"]),
                                      keys.TASK_STATE: torch.zeros(meta["encoder"]["config"]["task_state_dim"]),
                                      keys.INSTRUCTION: "press orange once"}).shape == (8, 4)


def _ddp_gradient_worker(rank: int, world: int, store_path: str, init_file: str) -> None:
    """Each rank: its own windows and noise; DDP's gradient must equal the mean of the ranks' local gradients."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    from recast_rl.objectives import SequentialFlowMatchingLoss
    from recast_rl.train.setup import freeze_unused_parameters, install_normalization, policy_for_store, window_data

    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    torch.manual_seed(0)
    store = DemoStore.open(store_path)
    policy = policy_for_store(store, "tiny", "shared")
    install_normalization(policy, store, torch.arange(store.num_episodes))
    data = window_data(store, policy, window=3, batch_size=2, stride=1, anchor="random", strict_length=True,
                       episodes=torch.arange(store.num_episodes), generator=torch.Generator().manual_seed(100 + rank))
    windows = data.sample()

    def loss_of(module):
        return SequentialFlowMatchingLoss(module, replicas=2, generator=torch.Generator().manual_seed(7 + rank))

    freeze_unused_parameters(policy, loss_of(policy), windows)
    local = copy.deepcopy(policy)
    loss_of(local)(windows)["loss_flow"].backward()
    local_grads = [p.grad.clone() for p in local.parameters() if p.requires_grad]
    ddp = DistributedDataParallel(loss_of(policy))
    ddp(windows)["loss_flow"].backward()
    averaged = [p.grad for p in policy.parameters() if p.requires_grad]

    everyone: list = [None] * world
    dist.all_gather_object(everyone, local_grads)
    assert not all(torch.equal(a, b) for a, b in zip(everyone[0], everyone[1], strict=True)), "ranks saw equal data"
    for i, grad in enumerate(averaged):
        torch.testing.assert_close(grad, (everyone[0][i] + everyone[1][i]) / 2, rtol=1e-5, atol=1e-7)
    dist.destroy_process_group()


@pytest.mark.slow
def test_ddp_averages_the_ranks_gradients(button_store, tmp_path):
    import torch.multiprocessing as mp

    mp.spawn(_ddp_gradient_worker, args=(2, str(button_store), str(tmp_path / "init")), nprocs=2, join=True)


def test_checkpoint_json_is_plain(button_store, tmp_path):
    """The state studies read tasks and groups straight from checkpoint.json."""
    out = tmp_path / "run"
    _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=2", "val_fraction=0", "env=ButtonCount"])
    meta = json.loads((RunDir(out).last / "checkpoint.json").read_text())
    assert meta["extra"]["tasks"] == {"ButtonCount": {"task_id": 1, "group": "ButtonCount"}}
    assert meta["extra"]["best_val"] is None and not RunDir(out).best.exists()


def test_the_env_config_node_is_recorded_with_its_field_overrides(button_store, tmp_path):
    """``env=NAME env.FIELD=VALUE``: the run's config holds the composed env config."""
    out = tmp_path / "run"
    _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=2", "val_fraction=0", "env=ButtonSequence",
          "env.max_episode_steps=80"])
    saved = RunDir(out).read_config()["env"]
    assert saved["task_id"] == "ButtonSequence-v1" and saved["max_episode_steps"] == 80
    assert read_checkpoint_metadata(RunDir(out).last)["extra"]["tasks"] == {
        "ButtonSequence": {"task_id": 0, "group": "ButtonSequence"}}


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [
    ["env.obs_mode=state", "env.max_episode_steps=40",  # eval.tasks null: the env node's fields: one press
     "~env.task_kwargs.program_distribution", "+env.task_kwargs.sequence=[orange]"],
    ["eval.tasks=[ButtonSequence]", "+eval.task_fields.obs_mode=state", "+eval.task_fields.max_episode_steps=40",
     "+eval.task_fields.task_kwargs={sequence: [orange]}"],  # each eval.tasks env by name, with task_fields
], ids=["env_node", "eval_tasks"])
def test_closed_loop_eval_rolls_the_ema_policy_out_in_the_env(button_store, tmp_path, overrides):
    out = tmp_path / "run"
    _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=2", "val_fraction=0", "env=ButtonSequence",
          "eval.every=2", "eval.episodes=2", *overrides])
    with open(out / "logs" / "train" / "scalars" / "eval" / "success_rate" / "ButtonSequence.csv") as f:
        rows = list(csv.reader(f))
    assert len(rows) == 1 and rows[0][0] == "2" and float(rows[0][1]) in (0.0, 0.5, 1.0)
    assert LossHistory.load(out).success == {"ButtonSequence": [(2, float(rows[0][1]))]}  # the learning curve


def test_ema_ramps_its_decay_and_copies_buffers():
    from recast_rl.train.optim import make_ema

    module = torch.nn.Linear(1, 1, bias=False)
    module.register_buffer("stat", torch.zeros(1))
    ema = make_ema(module, 0.9)
    expected = None
    for n, value in enumerate([1.0, 2.0, 4.0, 8.0]):
        with torch.no_grad():
            module.weight.fill_(value)
            module.stat.fill_(value)
        ema.update_parameters(module)
        decay = min(0.9, (1 + n) / (10 + n)) if n else None  # n averages so far; the first update copies
        expected = value if expected is None else decay * expected + (1 - decay) * value
        assert float(ema.module.weight) == pytest.approx(expected) and float(ema.module.stat) == value
    plain = make_ema(module, 0.9, warmup=False)
    plain.update_parameters(module)
    module.weight.data.fill_(0.0)
    plain.update_parameters(module)
    assert float(plain.module.weight) == pytest.approx(0.9 * 8.0)


def test_resume_reads_a_recipe_saved_before_write_repeats_as_writing_once(tmp_path):
    """A run saved before ``recipe.write_repeats`` (``next_press_weight``) existed trained with single writes (no
    next-press loss): resuming it with 1 (0) is the same config, with 4 (0.5) another one."""
    from omegaconf import OmegaConf

    from recast_rl.train.resume import check_run_dir
    from recast_rl.train.run_dir import RunDir

    run = RunDir(tmp_path)
    run.last.mkdir(parents=True)
    recipe = {"name": "paper", "window": 4, "burn_in": 0}
    run.write_config({"batch_size": 2, "recipe": recipe})
    cfg = OmegaConf.create({"resume": True})
    added = {"write_repeats": 1, "next_press_weight": 0.0}
    check_run_dir(cfg, run, {"batch_size": 2, "recipe": {**recipe, **added}})
    with pytest.raises(ValueError, match=r"recipe: saved .*'write_repeats': 1.*now .*'write_repeats': 4"):
        check_run_dir(cfg, run, {"batch_size": 2, "recipe": {**recipe, **added, "write_repeats": 4}})
    with pytest.raises(ValueError, match=r"recipe: saved .*'next_press_weight': 0.0.*now .*'next_press_weight': 0.5"):
        check_run_dir(cfg, run, {"batch_size": 2, "recipe": {**recipe, **added, "next_press_weight": 0.5}})


def test_a_second_run_into_a_locked_out_dir_is_refused_before_it_writes(button_store, tmp_path):
    """Two train.py runs into one out_dir: the one that does not hold the directory's lock stops before it writes
    config.yaml or a checkpoint (a second writer used to interleave loss.csv and delete live checkpoints)."""
    from recast_rl.core.lock import DirectoryLock, DirectoryLockedError

    out = tmp_path / "run"
    with DirectoryLock(out, "out_dir"):  # the first run, still writing
        with pytest.raises(DirectoryLockedError, match=rf"out_dir={out} is being written by another process"):
            _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=2",
                  "tasks={ButtonSequence: press, ButtonCount: count}"])
        assert sorted(p.name for p in out.iterdir()) == [".lock"]
    _run([f"data={button_store}", f"out_dir={out}", *TINY, "steps=2",
          "tasks={ButtonSequence: press, ButtonCount: count}"])
    assert (out / "config.yaml").is_file()


def test_a_resume_checks_its_store_and_names_a_damaged_config(button_store, tmp_path):
    """Resuming after the store grew would move episodes between the train and validation splits: refused,
    naming the store and what changed. An emptied or deleted config.yaml is named, not an AttributeError."""
    import shutil

    from recast_rl.collection.demos import collect_demos
    from recast_rl.envs.config import load_env_config

    store = tmp_path / "store"
    shutil.copytree(button_store, store)
    out = tmp_path / "run"
    args = [f"data={store}", f"out_dir={out}", *TINY, "steps=2", "tasks={ButtonSequence: press, ButtonCount: count}"]
    _run(args)
    sequence = load_env_config("ButtonSequence", {**SHORT, "task_kwargs": {"chunk_size": 8, "sequence": ["orange"]}})
    collect_demos(store, [sequence], 5, durable=False)  # one more ButtonSequence episode
    with pytest.raises(ValueError, match=rf"the demo store {store} changed since .*num_episodes: saved 7, now 8"):
        _run([*args, "resume=true"])
    (out / "config.yaml").write_text("")
    with pytest.raises(ValueError, match=r"config.yaml holds None; expected the run's config"):
        _run([*args, "resume=true"])
    (out / "config.yaml").unlink()
    with pytest.raises(FileNotFoundError, match=r"config.yaml is missing"):
        _run([*args, "resume=true"])
