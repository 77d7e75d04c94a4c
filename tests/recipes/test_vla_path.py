"""The VLA path end to end on camera images: a store collected with images, ``recipes/train.py encoder=hf`` on a
tiny random Qwen3-VL saved with ``save_pretrained`` (the real ``transformers`` classes, no download), a resume after
SIGKILL that reproduces the uninterrupted losses, ``recipes/evaluate.py`` on the checkpoint in a spawned worker,
``save_pretrained`` / ``from_pretrained``, and torchrun with two ranks (gloo)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from recast_rl import keys
from recast_rl.checkpoint import load_policy, read_checkpoint_metadata
from recast_rl.policy import RecastPolicy
from tests.recipes.test_train import _env, _free_port, _losses
from tests.support.recipes import kill_at_first_checkpoint, run_recipe

pytest.importorskip("transformers", reason="the HF encoder needs the `vlm` extra")
pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "train.py"
TASK = {"max_episode_steps": 96, "task_kwargs": {"sequence": ["orange"]}}  # one press: short episodes


@pytest.fixture(scope="module")
def rgb_store(tmp_path_factory) -> Path:
    """Three one-press ButtonSequence demos, obs_mode rgb: the base camera's 64x64 images and the proprio."""
    from recast_rl.collection.demos import collect_demos
    from recast_rl.envs.config import load_env_config

    path = tmp_path_factory.mktemp("vla") / "store"
    collect_demos(path, [load_env_config("ButtonSequence", {**TASK, "obs_mode": "rgb"})], 3, durable=False)
    return path


@pytest.fixture(scope="module")
def qwen_dir(tmp_path_factory) -> Path:
    from recast_rl.envs.tasks.programs import instruction_text
    from recast_rl.model.backbone.tiny_qwen import instruction_words, save_tiny_qwen3_vl

    words = instruction_words([instruction_text(["orange"]), "press blue twice, then orange three times"])
    assert "orange" in words and instruction_text(["orange"]).startswith("press")
    return save_tiny_qwen3_vl(tmp_path_factory.mktemp("qwen") / "tiny", words)


def _args(store: Path, qwen: Path, out: Path, train: str, *extra: str) -> list[str]:
    return [f"data={store}", f"out_dir={out}", "policy=tiny", "batch_size=2", "val_fraction=0",
            "schedule.warmup_steps=1", "progress=false", "log_every=1", "encoder=hf",
            f"encoder.name_or_path={qwen}", f"encoder.train={train}", *extra]


def test_train_resume_evaluate_and_share_with_the_hf_backbone(rgb_store, qwen_dir, tmp_path):
    full, killed = tmp_path / "full", tmp_path / "killed"
    args = ("steps=8", "checkpoint_every=2")
    done = subprocess.run([sys.executable, str(RECIPE), *_args(rgb_store, qwen_dir, full, "all", *args)],
                          cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    meta = read_checkpoint_metadata(full / "checkpoints" / "last")
    assert meta["encoder"]["type"] == "hf" and meta["encoder"]["config"]["cameras"] == ["base_camera"]

    command = [sys.executable, str(RECIPE), *_args(rgb_store, qwen_dir, killed, "all", *args)]
    killed_at = kill_at_first_checkpoint(command, killed, cwd=ROOT, env=_env())
    assert killed_at < 8, "the run finished before it was killed"
    resumed = subprocess.run([sys.executable, str(RECIPE), *_args(rgb_store, qwen_dir, killed, "all", *args),
                              "resume=true"], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    reference, logged = _losses(full), _losses(killed)
    assert sorted(logged) == sorted(reference) == list(range(1, 9))
    for step, values in logged.items():
        assert values == [reference[step][0]] * len(values), f"step {step}: {values} vs {reference[step]}"

    # the checkpoint through evaluate.py, in a spawned worker process (the policy travels pickled)
    evaluation = tmp_path / "eval"
    run_recipe("evaluate", [f"++policies={{hf: [{full / 'checkpoints' / 'last'}]}}", "envs=[ButtonSequence]",
                            "++envs.ButtonSequence.task_kwargs.sequence=[orange]",
                            "++envs.ButtonSequence.max_episode_steps=96", "++envs.ButtonSequence.obs_mode=rgb",
                            "episodes=2", "processes=1", "videos=0",
                            f"out_dir={evaluation}"])
    records = json.loads((evaluation / "episodes.json").read_text())
    assert len(records) == 2 and {r["policy"] for r in records} == {"hf"}

    # shared the field's way and read back: the same actions
    policy = load_policy(full / "checkpoints" / "last")
    shared = policy.save_pretrained(tmp_path / "shared")
    assert policy.encoder.task_state_dim == 0 and policy.encoder.cameras == ("base_camera",)
    obs = {keys.PROPRIO: torch.zeros(policy.encoder.proprio_dim), keys.INSTRUCTION: "press orange once",
           keys.IMAGES: {"base_camera": torch.full((3, 64, 64), 128, dtype=torch.uint8)}}
    actions = []
    for loaded in (policy, RecastPolicy.from_pretrained(shared)):
        loaded.noise_generator = torch.Generator().manual_seed(0)
        with torch.no_grad():
            actions.append(loaded.act(obs))
    assert actions[0].shape == (8, 4) and torch.equal(*actions)


def test_torchrun_two_ranks_train_lora_adapters_identically(rgb_store, qwen_dir, tmp_path):
    out = tmp_path / "ddp"
    args = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={_free_port()}",
            str(RECIPE), *_args(rgb_store, qwen_dir, out, "lora", "steps=2", "checkpoint_every=2")]
    done = subprocess.run(args, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    meta = read_checkpoint_metadata(out / "checkpoints" / "last")
    digests = meta["extra"]["rank_param_sha256"]
    assert len(digests) == 2 and digests[0] == digests[1]
    assert meta["encoder"]["backbone"]["name_or_path"] == str(qwen_dir.resolve())
    trained = load_policy(out / "checkpoints" / "last", use_ema=False)
    adapters = {n: p for n, p in trained.encoder.vlm.named_parameters() if p.requires_grad}
    assert adapters and all("lora_" in n for n in adapters)
    # peft starts every lora_B at zero: two optimiser steps moved them (the adapters trained, on both ranks alike)
    assert all(p.abs().sum() > 0 for n, p in adapters.items() if "lora_B" in n)
