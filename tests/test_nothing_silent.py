"""Nothing silent in checkpoints and the policy: a same-size corrupted weights file and an edited
checkpoint record are refused on load, naming the file or the record and the checksum expected;
a non-finite weight is refused naming the tensor; a record from before the checksums loads with a warning.
A fast state of the wrong shape at the policy boundary is refused against ``memory.state_shapes()``
before the memory reads it. Nothing is loaded into a policy, written or stepped."""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file
from tensordict import TensorDict

from recast_rl import checkpoint as ckpt
from recast_rl import keys
from recast_rl.checkpoint import CheckpointError, load_policy, load_training_state, save_checkpoint
from recast_rl.policy import RecastPolicy
from recast_rl.train.optim import make_ema

OBS = dict(action_dim=3, proprio_dim=5, task_state_dim=4)


def _policy(memory: str = "shared") -> RecastPolicy:
    torch.manual_seed(0)
    return RecastPolicy.from_preset("tiny", memory, **OBS)


@pytest.fixture
def saved(tmp_path) -> Path:
    policy = _policy()
    return save_checkpoint(tmp_path / "c", policy=policy, ema_policy=make_ema(policy, 0.5), step=3,
                           train_config={"lr": 3e-4})


def _snapshot(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir())}


def _record(path: Path) -> dict:
    return json.loads((path / ckpt.METADATA).read_text())


def test_the_record_holds_a_sha256_per_file_and_over_itself(saved):
    record = _record(saved)
    assert sorted(record["files"]) == [ckpt.EMA_WEIGHTS, ckpt.POLICY_WEIGHTS]
    assert record["record_sha256"] == ckpt.record_sha256(record)
    load_policy(saved)  # intact: loads


def test_a_same_size_corrupted_weights_file_is_refused(saved):
    """NaN bytes written over a weight of ema.safetensors, size unchanged."""
    file = saved / ckpt.EMA_WEIGHTS
    data = bytearray(file.read_bytes())
    size = len(data)
    data[-16:] = torch.full((4,), float("nan")).numpy().tobytes()  # the last tensor's last 4 float32
    file.write_bytes(bytes(data))
    assert file.stat().st_size == size
    before = _snapshot(saved)
    with pytest.raises(CheckpointError, match=r"ema\.safetensors is damaged \(modified or corrupted\): its sha256 is "
                                              r"[0-9a-f]{16}\.\.\., the record expects [0-9a-f]{16}\.\.\."):
        load_policy(saved)
    load_policy(saved, use_ema=False)  # the other file is intact
    assert _snapshot(saved) == before  # nothing written


@pytest.mark.parametrize(("entry", "edit"), [
    ("num_flow_steps", lambda r: r["policy_config"].update(num_flow_steps=1)),
    ("base_lr", lambda r: r["policy_config"]["memory"].update(base_lr=0.5)),
    ("train_config", lambda r: r["train_config"].update(lr=1.0)),
    ("files", lambda r: r["files"].update({ckpt.EMA_WEIGHTS: "0" * 64})),
], ids=["num_flow_steps", "base_lr", "train_config", "files"])
def test_an_edited_record_is_refused(saved, entry, edit):
    """editing the record (num_flow_steps, base_lr, ...) silently changed the policy."""
    record = _record(saved)
    edit(record)
    (saved / ckpt.METADATA).write_text(json.dumps(record, indent=1))
    before = _snapshot(saved)
    message = (r"checkpoint\.json: the record was modified after it was written \(its sha256 is [0-9a-f]{16}\.\.\., "
               r"record_sha256 says [0-9a-f]{16}\.\.\.\): an edited entry such as policy_config or train_config")
    with pytest.raises(CheckpointError, match=message):
        load_policy(saved)
    with pytest.raises(CheckpointError, match=message):
        load_training_state(saved, policy=_policy(), ema_policy=None, optimizer=None, scheduler=None)
    assert _snapshot(saved) == before


@pytest.mark.parametrize(("value", "message"), [
    (12345, r"record_sha256=12345 is invalid: expected a sha256 hex digest \(64 lowercase hex characters\)"),
    (None, r"record_sha256=None is invalid: expected a sha256 hex digest"),
])
def test_a_record_checksum_of_the_wrong_form_is_named(saved, value, message):
    record = _record(saved)
    record["record_sha256"] = value
    (saved / ckpt.METADATA).write_text(json.dumps(record))
    with pytest.raises(CheckpointError, match=message):
        load_policy(saved)


def _make_old(path: Path) -> None:
    """The record as checkpoints were written before the checksums (no files, no record_sha256)."""
    record = _record(path)
    del record["files"], record["record_sha256"]
    (path / ckpt.METADATA).write_text(json.dumps(record, indent=1))


def test_an_old_checkpoint_without_checksums_loads_with_a_warning(saved, caplog):
    _make_old(saved)
    with caplog.at_level(logging.WARNING, logger="recast_rl.checkpoint"):
        policy = load_policy(saved)
    assert "was written before checkpoints carried sha256 checksums" in caplog.text
    assert torch.equal(policy.expert.slots, load_policy(saved, use_ema=False).expert.slots)


@pytest.mark.parametrize("old", [False, True], ids=["checksummed", "old"])
def test_a_non_finite_weight_is_refused_naming_the_tensor(saved, old):
    """with or without checksums, a NaN or inf weight never reaches a policy."""
    file = saved / ckpt.EMA_WEIGHTS
    weights = load_file(str(file))
    name = sorted(k for k, v in weights.items() if v.is_floating_point() and v.numel())[0]
    weights[name].view(-1)[0] = float("inf")
    save_file(weights, str(file))
    if old:
        _make_old(saved)
    else:  # a record re-signed for the modified file: only the finiteness check stands between it and a policy
        record = _record(saved)
        record["files"][ckpt.EMA_WEIGHTS] = hashlib.sha256(file.read_bytes()).hexdigest()
        record["record_sha256"] = ckpt.record_sha256(record)
        (saved / ckpt.METADATA).write_text(json.dumps(record))
    with pytest.raises(CheckpointError, match=rf"ema\.safetensors: tensor '{name}' \[.*\] holds 1 non-finite entries "
                                              r"\(e\.g\. inf\); expected finite weights"):
        load_policy(saved)


# --- the fast state at the policy boundary ---------------------------------------------------------
def _obs(batch: int = 2) -> dict:
    gen = torch.Generator().manual_seed(5)
    return {keys.PROPRIO: torch.randn(batch, 5, generator=gen), keys.TASK_STATE: torch.randn(batch, 4, generator=gen),
            keys.INSTRUCTION: ["press orange once"] * batch}


def _policy_input(policy: RecastPolicy, state: dict[str, torch.Tensor], batch: int = 2) -> TensorDict:
    td = TensorDict(_obs(batch), batch_size=[batch])
    td.set(keys.IS_INIT, torch.zeros(batch, 1, dtype=torch.bool))
    td.set(keys.FAST_STATE, TensorDict(state, batch_size=[batch]))
    return td


@pytest.mark.parametrize("memory", ["shared", "layer_local"])
def test_a_fast_state_of_the_wrong_shape_is_refused_at_the_policy_boundary(memory):
    """a wrong-shaped ``w1`` failed as a raw size mismatch inside memory.py."""
    policy = _policy(memory).eval()
    shapes = policy.memory.state_shapes()
    good = {name: state.clone() for name, state in policy.initial_state(2).items()}
    with torch.no_grad():
        assert policy(_policy_input(policy, good)).get(keys.ACTION).shape == (2, policy.config.expert.chunk_size, 3)

    bad = {**good, "w1": torch.zeros(2, *shapes["w1"][:-1], shapes["w1"][-1] + 1)}
    td = _policy_input(policy, bad)
    expected = [2, *shapes["w1"]]
    with pytest.raises(ValueError, match=(
            rf"'fast_state'\.w1 has shape \[{', '.join(map(str, bad['w1'].shape))}\]; expected "
            rf"\[{', '.join(map(str, expected))}\] \(batch 2 x memory\.state_shapes\(\)\['w1'\]=")):
        policy(td)  # raised before the memory reads the state
    assert keys.ACTION not in td and keys.NEXT_FAST_STATE not in td.keys(True)  # nothing written

    missing = {k: v for k, v in good.items() if k != "b2"}
    with pytest.raises(ValueError, match=r"'fast_state' holds fields \['b1', 'w1', 'w2'\]; expected "
                                         r"\['b1', 'b2', 'w1', 'w2'\] \(memory\.state_shapes\(\)"):
        policy(_policy_input(policy, missing))


def test_a_run_directory_given_as_a_checkpoint_points_to_its_checkpoints(tmp_path):
    """``evaluate.py '+policies.a=[RUN_DIR]'`` said only "checkpoint.json is missing"."""
    import os

    from recast_rl.checkpoint import read_checkpoint_metadata

    run = tmp_path / "run"
    (run / "checkpoints" / "step_0000002").mkdir(parents=True)
    (run / "checkpoints" / "step_0000002" / "checkpoint.json").write_text("{}")
    os.symlink("step_0000002", run / "checkpoints" / "last")
    with pytest.raises(CheckpointError, match=rf"it is a training run's directory, not a checkpoint: expected one of "
                                              rf"its checkpoints, {run}/checkpoints/last \(last: the latest step"):
        read_checkpoint_metadata(run)
    with pytest.raises(CheckpointError, match=r"a run's checkpoints/ directory, not a checkpoint"):
        read_checkpoint_metadata(run / "checkpoints")
    with pytest.raises(CheckpointError, match=r"is not a complete checkpoint$"):
        read_checkpoint_metadata(tmp_path)  # any other directory: no hint
