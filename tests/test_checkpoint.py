"""Checkpoints: exact round trips, every memory kind, clear errors, atomic writes, no pickle."""

from __future__ import annotations

import json

import pytest
import torch

from recast_rl import checkpoint as ckpt
from recast_rl.checkpoint import CheckpointError, load_policy, load_training_state, save_checkpoint
from recast_rl.policy import RecastPolicy
from recast_rl.train.optim import make_ema, make_optimizer, make_scheduler

OBS = dict(action_dim=3, proprio_dim=5, task_state_dim=4)


def _policy(memory="shared", seed=0, preset="tiny"):
    torch.manual_seed(seed)
    policy = RecastPolicy.from_preset(preset, memory, **OBS)
    policy.normalizer.set_statistics("proprio", torch.arange(5.0), torch.full((5,), 2.0))
    return policy


def _train(policy, steps=3, seed=0):
    """A few real optimiser steps on a parameter-touching loss, with EMA and schedule."""
    ema = make_ema(policy, 0.5)
    optimizer = make_optimizer(policy, lr=1e-2, weight_decay=0.1)
    scheduler = make_scheduler(optimizer, warmup_steps=1, total_steps=10)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        loss = sum((p * torch.randn(p.shape, generator=gen)).sum() for p in policy.parameters())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()
        ema.update_parameters(policy)
    return ema, optimizer, scheduler


def _obs(batch=2):
    gen = torch.Generator().manual_seed(5)
    return {"proprio": torch.randn(batch, 5, generator=gen), "task_state": torch.randn(batch, 4, generator=gen),
            "instruction": ["press orange once"] * batch}


def _act(policy, seed=9):
    policy.eval().reset()
    policy.noise_generator = torch.Generator().manual_seed(seed)
    return policy.act(_obs())


@pytest.mark.parametrize("memory", ["shared", "layer_local", "none"])
def test_load_policy_rebuilds_the_ema_and_raw_policy_exactly(tmp_path, memory):
    policy = _policy(memory)
    ema, optimizer, scheduler = _train(policy)
    save_checkpoint(tmp_path / "c", policy=policy, ema_policy=ema, optimizer=optimizer, scheduler=scheduler,
                    step=3, train_config={"lr": 1e-2}, extra={"tasks": {"A": {"task_id": 0, "group": "g"}}})
    loaded_ema = load_policy(tmp_path / "c")
    loaded_raw = load_policy(tmp_path / "c", use_ema=False)
    assert loaded_ema.config.memory_kind == memory and not loaded_ema.training
    for name, value in ema.module.state_dict().items():
        assert torch.equal(loaded_ema.state_dict()[name], value), name
    for name, value in policy.state_dict().items():
        assert torch.equal(loaded_raw.state_dict()[name], value), name
    # the EMA differs from the raw weights after 3 steps at decay 0.5, and the normaliser travels
    assert not torch.equal(loaded_ema.expert.slots, loaded_raw.expert.slots)
    assert torch.equal(loaded_ema.normalizer.proprio_mean, torch.arange(5.0))
    torch.testing.assert_close(_act(loaded_ema), _act(ema.module), rtol=0, atol=0)
    meta = ckpt.read_checkpoint_metadata(tmp_path / "c")
    assert meta["step"] == 3 and meta["extra"]["tasks"]["A"]["group"] == "g" and meta["ema_n_averaged"] == 3


def test_resumed_optimizer_continues_exactly_like_the_original(tmp_path):
    policy = _policy()
    ema, optimizer, scheduler = _train(policy, steps=2)
    save_checkpoint(tmp_path / "c", policy=policy, ema_policy=ema, optimizer=optimizer, scheduler=scheduler,
                    step=2, rng_state={"data": torch.Generator().manual_seed(3).get_state()})
    fresh = _policy(seed=1)  # other initial weights: everything must come from the checkpoint
    fresh_ema = make_ema(fresh, 0.5)
    fresh_opt = make_optimizer(fresh, lr=1e-2, weight_decay=0.1)
    fresh_sched = make_scheduler(fresh_opt, warmup_steps=1, total_steps=10)
    state = load_training_state(tmp_path / "c", policy=fresh, ema_policy=fresh_ema, optimizer=fresh_opt,
                                scheduler=fresh_sched)
    assert state["step"] == 2
    assert torch.equal(state["rng_state"]["data"], torch.Generator().manual_seed(3).get_state())
    assert fresh_sched.get_last_lr() == scheduler.get_last_lr()
    # one more identical step on both: identical parameters and EMA
    for model, avg, opt, sched in ((policy, ema, optimizer, scheduler), (fresh, fresh_ema, fresh_opt, fresh_sched)):
        gen = torch.Generator().manual_seed(42)
        loss = sum((p * torch.randn(p.shape, generator=gen)).sum() for p in model.parameters())
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        avg.update_parameters(model)
    for (name, a), b in zip(policy.state_dict().items(), fresh.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    for a, b in zip(ema.parameters(), fresh_ema.parameters(), strict=True):
        assert torch.equal(a, b)


def test_another_architecture_is_refused_naming_the_difference(tmp_path):
    policy = _policy("shared")
    save_checkpoint(tmp_path / "c", policy=policy, step=0)
    with pytest.raises(CheckpointError, match="memory_kind: checkpoint 'shared', policy 'layer_local'"):
        load_training_state(tmp_path / "c", policy=_policy("layer_local"), ema_policy=None, optimizer=None,
                            scheduler=None)
    # weights of another architecture under a matching JSON record: a shape mismatch naming the file
    small = _policy("shared", preset="small")
    save_checkpoint(tmp_path / "s", policy=small, step=0)
    (tmp_path / "c" / ckpt.POLICY_WEIGHTS).write_bytes((tmp_path / "s" / ckpt.POLICY_WEIGHTS).read_bytes())
    with pytest.raises(CheckpointError, match=r"policy\.safetensors is damaged \(modified or corrupted\)"):
        load_policy(tmp_path / "c", use_ema=False)  # the record's sha256 of the file no longer matches
    record = json.loads((tmp_path / "c" / ckpt.METADATA).read_text())  # a record re-signed for the swapped file
    record["files"][ckpt.POLICY_WEIGHTS] = json.loads((tmp_path / "s" / ckpt.METADATA).read_text())["files"][
        ckpt.POLICY_WEIGHTS]
    record["record_sha256"] = ckpt.record_sha256(record)
    (tmp_path / "c" / ckpt.METADATA).write_text(json.dumps(record))
    with pytest.raises(CheckpointError, match=r"policy\.safetensors does not fit.*shape mismatch"):
        load_policy(tmp_path / "c", use_ema=False)
    with pytest.raises(CheckpointError, match="holds no EMA weights"):
        load_policy(tmp_path / "s")


def test_damaged_checkpoints_fail_with_the_file_and_the_problem(tmp_path):
    policy = _policy()
    ema, _, _ = _train(policy, steps=1)
    path = save_checkpoint(tmp_path / "c", policy=policy, ema_policy=ema, step=1)
    weights = path / ckpt.EMA_WEIGHTS
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"ema\.safetensors cannot be read as safetensors"):
        load_policy(path)
    (path / ckpt.METADATA).write_text('{"format": "recast-rl-checkpoint", "vers')
    with pytest.raises(CheckpointError, match=r"checkpoint\.json is not valid JSON"):
        load_policy(path)
    (path / ckpt.METADATA).unlink()
    with pytest.raises(CheckpointError, match=r"checkpoint\.json is missing"):
        load_policy(path)
    with pytest.raises(CheckpointError, match="is not a checkpoint directory"):
        load_policy(tmp_path / "nowhere")


def test_a_crash_mid_write_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch):
    old = _policy(seed=0)
    save_checkpoint(tmp_path / "c", policy=old, ema_policy=make_ema(old, 0.9), step=1)
    new = _policy(seed=1)
    real_save = ckpt.save_file
    calls = []

    def crash_on_second_file(tensors, filename, *args, **kwargs):
        calls.append(filename)
        if len(calls) == 2:  # policy.safetensors written, ema.safetensors half-written: the process dies
            with open(filename, "wb") as f:
                f.write(b"\x00" * 10)
            raise KeyboardInterrupt("killed")
        return real_save(tensors, filename, *args, **kwargs)

    monkeypatch.setattr(ckpt, "save_file", crash_on_second_file)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path / "c", policy=new, ema_policy=make_ema(new, 0.9), step=2)
    monkeypatch.setattr(ckpt, "save_file", real_save)
    assert all(".tmp-" in str(c) for c in calls)  # nothing was written at the checkpoint's own path
    restored = load_policy(tmp_path / "c")
    assert ckpt.read_checkpoint_metadata(tmp_path / "c")["step"] == 1
    assert torch.equal(restored.expert.slots, old.expert.slots)
    # replacing works and leaves no temporary directories behind
    save_checkpoint(tmp_path / "c", policy=new, ema_policy=make_ema(new, 0.9), step=2)
    assert torch.equal(load_policy(tmp_path / "c").expert.slots, new.expert.slots)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]


def test_loading_never_unpickles(tmp_path, monkeypatch):
    policy = _policy()
    ema, optimizer, scheduler = _train(policy, steps=1)
    save_checkpoint(tmp_path / "c", policy=policy, ema_policy=ema, optimizer=optimizer, scheduler=scheduler, step=1)

    def refuse(*args, **kwargs):
        raise AssertionError("a checkpoint load went through pickle")

    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr("pickle.load", refuse)
    monkeypatch.setattr("pickle.loads", refuse)
    load_policy(tmp_path / "c")
    fresh = _policy()
    opt = make_optimizer(fresh, lr=1e-2, weight_decay=0.1)
    load_training_state(tmp_path / "c", policy=fresh, ema_policy=make_ema(fresh, 0.5), optimizer=opt,
                        scheduler=make_scheduler(opt, warmup_steps=1, total_steps=10))
    meta = json.loads((tmp_path / "c" / ckpt.METADATA).read_text())
    assert meta["optimizer"]["param_groups"][0]["betas"] == [0.9, 0.95]
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [
        "checkpoint.json", "ema.safetensors", "policy.safetensors", "training.safetensors"]


def test_a_checkpoint_from_before_a_new_config_field_resumes_with_its_default(tmp_path):
    """A record written before a field existed (here: memory.weight_norm, encoder.state_token) reads the
    missing field as its default; a recorded value that differs is still refused."""
    policy = _policy("shared")
    save_checkpoint(tmp_path / "c", policy=policy, step=4)
    record = json.loads((tmp_path / "c" / ckpt.METADATA).read_text())
    del record["policy_config"]["memory"]["weight_norm"]
    del record["encoder"]["config"]["state_token"]
    record["record_sha256"] = ckpt.record_sha256(record)
    (tmp_path / "c" / ckpt.METADATA).write_text(json.dumps(record))
    state = load_training_state(tmp_path / "c", policy=_policy("shared"), ema_policy=None, optimizer=None,
                                scheduler=None)
    assert state["step"] == 4
    record["policy_config"]["memory"]["weight_norm"] = True
    record["record_sha256"] = ckpt.record_sha256(record)
    (tmp_path / "c" / ckpt.METADATA).write_text(json.dumps(record))
    with pytest.raises(CheckpointError, match="weight_norm: checkpoint True, policy False"):
        load_training_state(tmp_path / "c", policy=_policy("shared"), ema_policy=None, optimizer=None,
                            scheduler=None)


def _with_memory_field(path, name: str, value) -> None:
    """Rewrite the checkpoint record at ``path`` as if it had been saved with ``memory.<name>=value``."""
    record = json.loads((path / ckpt.METADATA).read_text())
    record["policy_config"]["memory"][name] = value
    record["record_sha256"] = ckpt.record_sha256(record)
    (path / ckpt.METADATA).write_text(json.dumps(record))


@pytest.mark.parametrize(("name", "default", "other"), [
    ("write_gate", "none", "token"), ("write_gate_init", 0.0, -2.0), ("w0_init", 1.0, 0.3),
    ("out_proj_init", "default", "zero")])
def test_a_checkpoint_with_a_removed_memory_field_loads_at_its_default_and_is_refused_otherwise(
        tmp_path, name, default, other):
    """A checkpoint saved while a removed option existed recorded it: at its default it loads (the behaviour
    is today's), at another value it is refused with the field, its value and that it was removed."""
    save_checkpoint(tmp_path / "c", policy=_policy("shared"), step=4)
    _with_memory_field(tmp_path / "c", name, default)
    assert load_training_state(tmp_path / "c", policy=_policy("shared"), ema_policy=None, optimizer=None,
                               scheduler=None)["step"] == 4
    assert load_policy(tmp_path / "c", use_ema=False).config == _policy("shared").config
    _with_memory_field(tmp_path / "c", name, other)
    message = rf"memory\.{name}={other!r}: this option was removed \(the last commit that had it is c0274f9"
    with pytest.raises(CheckpointError, match=message):
        load_training_state(tmp_path / "c", policy=_policy("shared"), ema_policy=None, optimizer=None,
                            scheduler=None)
    with pytest.raises(CheckpointError, match=message):
        load_policy(tmp_path / "c", use_ema=False)
