"""so101_rollout: trials of a saved checkpoint on the simulated SO-101 through a TorchRL Collector."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from recast_rl import keys
from tests.support.so101 import (
    MAX_STEPS,
    STATE_ONLY,
    WRIST,
    rollout_config,
    rollout_recipe,
    save_tiny_checkpoint,
)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("so101") / "ckpt", STATE_ONLY)


def test_two_trials_logged_with_fast_state_carried_and_reset(checkpoint, tmp_path):
    _check_trials(tmp_path, checkpoint, STATE_ONLY, video=False)


@pytest.mark.slow
def test_wrist_camera_trials_with_video_resized_for_the_policy(tmp_path):
    checkpoint = save_tiny_checkpoint(tmp_path / "ckpt", WRIST)  # the policy reads 32x32
    rollouts = _check_trials(tmp_path, checkpoint, {**WRIST, "camera_size": [40, 48]}, video=True)
    assert rollouts[0].get(keys.camera_key("wrist")).shape[-2:] == (32, 32)  # torchrl Resize, once per call
    info = json.loads((tmp_path / "out" / "lerobot" / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.wrist"]["shape"] == [40, 48, 3]  # recorded as the camera sees


@pytest.mark.slow
def test_wrist_camera_trials_with_the_hugging_face_backbone(tmp_path):
    """A checkpoint of the tiny random Qwen3-VL backbone (frozen, referenced by path) runs its trials the same way."""
    pytest.importorskip("transformers", reason="the HF encoder needs the `vlm` extra")
    from recast_rl.model.backbone.tiny_qwen import instruction_words, save_tiny_qwen3_vl

    qwen = save_tiny_qwen3_vl(tmp_path / "qwen", instruction_words(["press orange once, then blue twice"]))
    checkpoint = save_tiny_checkpoint(tmp_path / "ckpt", WRIST, encoder={"type": "hf", "name_or_path": str(qwen)})
    rollouts = _check_trials(tmp_path, checkpoint, WRIST, video=False)
    assert rollouts[0].get(keys.camera_key("wrist")).shape[-2:] == (32, 32)


def test_sim_env_is_built_from_the_env_config_with_the_recipe_safety_options(checkpoint, tmp_path):
    """backend=sim: the task of env= (its task kwargs, obs_mode, limit) under the recipe's safety filter."""
    from recast_rl.checkpoint import load_policy
    from recast_rl.envs.so101.recorder import StepRecorder
    from recast_rl.envs.so101.sim_backend import SO101SimBackend
    from recast_rl.envs.tasks.programs import ProgramDistribution

    recipe = rollout_recipe()
    two = {"program_distribution": {"lengths": [2], "exclude": ["T1"]}}
    policy = load_policy(checkpoint)
    cfg = rollout_config(tmp_path, checkpoint, STATE_ONLY, two, record_lerobot=True, max_relative_target=3.0)
    env = recipe.make_rollout_env(cfg, policy)
    try:
        recorder = env.base_env.backend
        assert isinstance(recorder, StepRecorder) and isinstance(recorder.backend, SO101SimBackend)
        task = recorder.backend.sim.unwrapped  # the raw ManiSkill task
        assert task.program_distribution == ProgramDistribution(lengths=(2,), exclude=("T1",))
        assert task.chunk_size == 4  # the success hold counts policy calls of the config's H
        assert recorder.cameras == () and recorder.task_state_dim > 0  # obs_mode: state
        assert env.transform[0].max_steps == MAX_STEPS  # max_episode_steps=null: the env config's
        assert env.base_env.safety.max_relative.tolist() == [3.0] * 6
        for seed in range(3):  # episodes draw their programs from that distribution: length 2 only
            env.set_seed(seed)
            env.reset()
            assert task.program_length.tolist() == [2]
    finally:
        env.close()
    env = recipe.make_rollout_env(rollout_config(tmp_path, checkpoint, STATE_ONLY, two, max_episode_steps=8), policy)
    try:
        assert isinstance(env.base_env.backend, SO101SimBackend) and env.transform[0].max_steps == 8
    finally:
        env.close()


def test_sim_rollout_refuses_what_would_run_another_task(checkpoint, tmp_path):
    from recast_rl.checkpoint import load_policy

    recipe = rollout_recipe()
    policy = load_policy(checkpoint)  # H=4
    with pytest.raises(ValueError, match=r"policy chunk_size=4 differs from the env config's chunk_size=8"):
        recipe.make_rollout_env(rollout_config(tmp_path, checkpoint, "SO101ButtonSequence"), policy)
    with pytest.raises(ValueError, match=r"policy chunk_size=4 differs"):
        recipe.run_trials(rollout_config(tmp_path, checkpoint, "SO101ButtonSequence"), policy)
    assert not (tmp_path / "out").exists()  # refused before the trial log is started: out_dir= stays reusable
    with pytest.raises(ValueError, match=r"env=ButtonSequence has backend='physx_cpu'.*'so101_sim'"):
        recipe.make_rollout_env(rollout_config(tmp_path, checkpoint, "ButtonSequence"), policy)
    t1 = {"task_kwargs": {"sequence": "T1"}}  # the old way to pick the task: now the env config's job
    with pytest.raises(
        ValueError, match=r"backend_kwargs=\{'task_kwargs': \{'sequence': 'T1'\}\} given with backend=sim"
    ):
        recipe.make_rollout_env(rollout_config(tmp_path, checkpoint, STATE_ONLY, backend_kwargs=t1), policy)
    with pytest.raises(ValueError, match=r"instruction='press red' given with backend=sim"):
        recipe.make_rollout_env(rollout_config(tmp_path, checkpoint, STATE_ONLY, instruction="press red"), policy)
    with pytest.raises(ValueError, match=r"max_episode_steps=null with backend='lerobot'"):
        # before any port opens
        recipe.make_rollout_env(rollout_config(tmp_path, checkpoint, STATE_ONLY, backend="lerobot"), policy)


def test_camera_configs_from_the_command_line():
    from lerobot.cameras.opencv import OpenCVCameraConfig

    recipe = rollout_recipe()
    one = recipe.camera_configs({"wrist": {"index_or_path": 0, "fps": 30, "width": 640, "height": 480}})
    assert isinstance(one["wrist"], OpenCVCameraConfig) and (one["wrist"].width, one["wrist"].height) == (640, 480)
    two = recipe.camera_configs({"left": {"wrist": {"index_or_path": 0}}, "right": {"wrist": {"index_or_path": 2}}})
    assert two["right"]["wrist"].index_or_path == 2


def _check_trials(tmp_path: Path, checkpoint: Path, env_fields: dict, *, video: bool) -> list:
    from recast_rl.checkpoint import load_policy

    recipe = rollout_recipe()
    cfg = rollout_config(tmp_path, checkpoint, env_fields, video=video, record_lerobot=True)
    assert cfg.max_episode_steps is None  # the env config's limit, MAX_STEPS
    policy = load_policy(cfg.checkpoint, use_ema=True)
    rollouts = []
    run_trial = recipe.run_trial  # the library's recast_rl.evaluation.trials.run_trial, as the recipe calls it

    def keep(*args, **kwargs):
        record, rollout = run_trial(*args, **kwargs)
        rollouts.append(rollout)
        return record, rollout

    recipe.run_trial = keep
    with torch.no_grad():
        records = recipe.run_trials(cfg, policy)

    out = Path(cfg.out_dir)
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    with open(out / "trials.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["trial"] for r in rows] == [0, 1] and [int(r["trial"]) for r in table] == [0, 1]
    assert [r["seed"] for r in rows] == [cfg.seed, cfg.seed + 1]
    expected_fields = {
        "trial", "seed", "instruction", "success", "sim_success", "env_steps", "policy_calls", "wall_s",
        "latency_ms_mean", "latency_ms_p50", "latency_ms_max", "video",
    }  # fmt: skip
    assert set(rows[0]) == expected_fields and set(table[0]) == expected_fields
    H = policy.config.expert.chunk_size
    for row, rollout, record in zip(rows, rollouts, records, strict=True):
        sim_ok = bool(rollout.get(("next", keys.SUCCESS)).any())
        assert row["success"] is sim_ok and row["sim_success"] is sim_ok  # scripted from the sim's flag
        assert row["policy_calls"] == rollout.shape[0] and row["env_steps"] <= MAX_STEPS
        assert row["env_steps"] == (MAX_STEPS if not sim_ok else row["env_steps"])
        assert row["policy_calls"] == -(-row["env_steps"] // H)  # one call per chunk of H env steps
        assert 0 < row["latency_ms_p50"] <= row["latency_ms_max"] and row["wall_s"] > 0
        assert row["instruction"]
        if video:
            assert (out / row["video"]).stat().st_size > 0
        else:
            assert row["video"] is None
        assert record.trial == row["trial"]

        is_init = rollout.get(keys.IS_INIT).reshape(-1)
        assert is_init.tolist() == [True] + [False] * (rollout.shape[0] - 1)  # one episode per trial
        read = rollout.get(keys.FAST_STATE)  # W_t each call read, [calls]
        written = rollout.get(keys.NEXT_FAST_STATE)  # W_{t+1}
        w0 = policy.initial_state(1)[0]
        assert all(torch.equal(read[0].get(k), w0.get(k)) for k in keys.FAST_STATE_FIELDS)  # reset at the start
        for t in range(1, rollout.shape[0]):  # carried: call t reads what call t-1 wrote
            assert all(torch.equal(read[t].get(k), written[t - 1].get(k)) for k in keys.FAST_STATE_FIELDS)
        assert not torch.equal(written[0].get("w1"), w0.get("w1"))  # and it moves
        assert not torch.equal(written[-1].get("w1"), written[0].get("w1"))
    # the second trial started from W_0 again although the first ended with a moved state
    assert policy.memory.drift(rollouts[1].get(keys.FAST_STATE)[:1]).max() == 0
    _check_recorded_lerobot(out, rows, rollouts, H, tmp_path)
    return rollouts


def _check_recorded_lerobot(out: Path, rows: list[dict], rollouts: list, H: int, tmp_path: Path) -> None:
    """record_lerobot: one LeRobot frame per env step, read back through the importer."""
    from recast_rl.data import DemoStore
    from recast_rl.data.lerobot_import import import_lerobot_dataset
    from recast_rl.envs.so101.joints import JointTable

    import_lerobot_dataset(out / "lerobot", tmp_path / "store", chunk_size=H)
    store = DemoStore.open(tmp_path / "store")
    table = JointTable.for_arms(("",))
    lower, upper = torch.as_tensor(table.lower).float(), torch.as_tensor(table.upper).float()
    assert [e.length for e in store.episodes()] == [r["env_steps"] for r in rows]
    for e, (row, rollout) in enumerate(zip(rows, rollouts, strict=True)):
        frames = store.episode(e)
        assert frames.get_non_tensor(keys.INSTRUCTION) == row["instruction"]
        # the observation a chunk starts from is the one the policy saw
        assert torch.equal(frames.get(keys.PROPRIO)[::H], rollout.get(keys.PROPRIO))
        commanded = rollout.get(keys.ACTION).reshape(-1, lower.shape[0])[: row["env_steps"]]  # [T, 6]
        sent = torch.maximum(torch.minimum(commanded, upper), lower)  # the env's joint-limit clipping
        assert torch.allclose(frames.get(keys.ACTION), sent, atol=1e-5)


def test_hardware_needs_a_success_prompt_and_prompts_are_injected(checkpoint, tmp_path):
    from recast_rl.checkpoint import load_policy

    recipe = rollout_recipe()
    policy = load_policy(checkpoint)
    with pytest.raises(ValueError, match="reports no task success; pass success_fn"):
        recipe.run_trials(rollout_config(tmp_path, checkpoint, STATE_ONLY, backend="lerobot", max_episode_steps=8),
                          policy)
    asked, ready = [], []
    cfg = rollout_config(tmp_path, checkpoint, STATE_ONLY, max_episode_steps=4)
    with torch.no_grad():
        records = recipe.run_trials(
            cfg,
            policy,
            success_fn=lambda trial, rollout: asked.append((trial, rollout.shape[0])) or trial == 1,
            ready_fn=ready.append,
        )
    assert ready == [0, 1] and [a[0] for a in asked] == [0, 1]
    assert [r.success for r in records] == [False, True]  # the operator's answer, not the sim's flag
    with pytest.raises(FileExistsError, match=r"trials\.jsonl exists"):
        recipe.run_trials(cfg, policy, success_fn=lambda trial, rollout: True)


def test_real_arm_path_on_the_fake_serial_line(monkeypatch, tmp_path):
    """backend=lerobot: LeRobot's SOFollower on the fake Feetech line (the only fake: the serial
    boundary). Prompts are injected, the servos receive the clipped targets, torque is released."""
    from recast_rl.checkpoint import save_checkpoint
    from recast_rl.policy import RecastPolicy
    from tests.envs.so101.conftest import calibrated_line, write_calibration
    from tests.envs.so101.fake_feetech import install

    def refuse(*args, **kwargs):
        raise AssertionError(f"input() was called: {args}")

    monkeypatch.setattr("builtins.input", refuse)
    line = calibrated_line()
    install(monkeypatch, {"/dev/ttyFAKE0": line})
    write_calibration(tmp_path, "so101")
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", action_dim=6, proprio_dim=6)  # hardware: joints only
    checkpoint = save_checkpoint(tmp_path / "ckpt", policy=policy, ema_policy=policy, step=0)
    backend = {"port": "/dev/ttyFAKE0", "calibration_dir": str(tmp_path), "control_hz": 1000}
    cfg = rollout_config(
        tmp_path, checkpoint, "SO101ButtonSequence", backend="lerobot", backend_kwargs=backend, max_episode_steps=8,
        max_relative_target=2.0, instruction="press the red button", record_lerobot=True,
    )  # fmt: skip
    from recast_rl.checkpoint import load_policy

    ready, judged = [], []
    with torch.no_grad():
        records = rollout_recipe().run_trials(
            cfg,
            load_policy(checkpoint),
            success_fn=lambda trial, rollout: judged.append(trial) or True,
            ready_fn=ready.append,
        )
    assert ready == [0, 1] and judged == [0, 1]
    assert [(r.success, r.sim_success, r.env_steps, r.instruction) for r in records] == [
        (True, None, 8, "press the red button")
    ] * 2
    goals = line.written("Goal_Position")
    assert len(goals) == 6 * 8 * 2  # one target per motor per env step, nothing else
    released = {w.motor_id for w in line.writes if w.register == "Torque_Enable" and w.value == 0}
    assert released == set(range(1, 7))  # the env was closed: torque off on every motor
    from recast_rl.data import DemoStore
    from recast_rl.data.lerobot_import import import_lerobot_dataset

    import_lerobot_dataset(Path(cfg.out_dir) / "lerobot", tmp_path / "store", chunk_size=4)
    frames = DemoStore.open(tmp_path / "store").episode(0)
    step = (frames.get(keys.ACTION) - frames.get(keys.PROPRIO)).abs()  # [T, 6] commanded change per step
    assert step.max() <= 2.0 + 1e-4  # max_relative_target, as the servos received it
