"""Fast-state snapshots: exact round trips, a real rollout's state, every refusal, atomic writes."""

from __future__ import annotations

import hashlib
import json
import os

import pytest
import torch
from safetensors.torch import save as tensors_to_bytes
from tensordict import TensorDict
from torchrl.envs import Compose, InitTracker, TransformedEnv

from recast_rl import keys
from recast_rl.envs.transforms import ChunkedActions
from recast_rl.evaluation import snapshot as snap
from recast_rl.evaluation.snapshot import (
    FastStateSnapshotError,
    load_fast_state,
    save_fast_state,
    snapshot_from_policy_state,
)
from recast_rl.policy import RecastPolicy
from tests.support.toy_env import ToyEnv

OBS = dict(action_dim=3, proprio_dim=5, task_state_dim=4)  # ToyEnv's sizes


def _policy(memory="shared", seed=0, **overrides):
    torch.manual_seed(seed)
    policy = RecastPolicy.from_preset("tiny", memory, **OBS, **overrides).eval()
    policy.noise_generator = torch.Generator().manual_seed(7)
    return policy


def _random_state(policy, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict({name: torch.randn(shape, generator=gen) for name, shape in policy.memory.state_shapes().items()},
                      batch_size=[])


def _rollout(policy, steps=3, num_envs=2):
    """A real TorchRL rollout on the toy env (chunked actions, InitTracker, the policy's primer): [B, T]."""
    env = TransformedEnv(ToyEnv((9,) * num_envs), Compose(ChunkedActions(), InitTracker(),
                                                          policy.make_tensordict_primer()))
    with torch.no_grad():
        return env.rollout(steps, policy, break_when_any_done=False)


def _assert_states_equal(a, b):
    for name in keys.FAST_STATE_FIELDS:
        assert torch.equal(a.get(name), b.get(name)), name


def _load_refuses(path, policy, tensors, match: str) -> None:
    """With ``tensors`` written as the snapshot's state file, loading it is refused with ``match``."""
    _rewrite_state_file(path, tensors)
    with pytest.raises(FastStateSnapshotError, match=match):
        load_fast_state(path, policy=policy)


def _rewrite_state_file(path, tensors):
    """Replace state.safetensors and its recorded sha256 (the documented format), to craft bad contents."""
    data = tensors_to_bytes(tensors)
    (path / snap.STATE_FILE).write_bytes(data)
    record = json.loads((path / snap.RECORD).read_text())
    record["state_sha256"] = hashlib.sha256(data).hexdigest()
    (path / snap.RECORD).write_text(json.dumps(record))


@pytest.mark.parametrize("memory", ["shared", "layer_local"])
def test_round_trip_restores_values_and_record_exactly(tmp_path, memory, monkeypatch):
    policy = _policy(memory)
    state = _random_state(policy)
    meta = {"source_task": "ButtonSequence-T1", "seed": 3, "calls": 12, "outcome": "success", "pair": (1, 2)}
    original = snapshot_from_policy_state(state, policy, meta=meta)
    path = save_fast_state(tmp_path / "snap", original)
    assert sorted(p.name for p in path.iterdir()) == ["snapshot.json", "state.safetensors"]

    def refuse(*args, **kwargs):
        raise AssertionError("a snapshot load went through pickle")

    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr("pickle.loads", refuse)
    loaded = load_fast_state(path, policy=policy)
    _assert_states_equal(loaded.state, state)
    assert loaded.state.batch_size == torch.Size([]) and loaded.state.device == torch.device("cpu")
    assert loaded.memory_kind == memory
    assert loaded.state_shapes == policy.memory.state_shapes()
    if memory == "layer_local":  # one state per site: J leads every field
        assert loaded.state_shapes["w1"] == (policy.config.memory.num_sites, 8, 16)
    assert loaded.policy_config == policy.config.to_dict()
    assert loaded.meta == {**meta, "pair": [1, 2]}  # stored as JSON
    assert loaded.memory_fingerprint == original.memory_fingerprint == snap.memory_fingerprint(policy)
    # the snapshot copied the values: changing the source state afterwards does not reach it
    state.get("w1").zero_()
    assert not torch.equal(original.state.get("w1"), state.get("w1"))


@pytest.mark.parametrize("memory", ["shared", "layer_local"])
def test_a_rollouts_final_state_reloads_and_continues_like_the_original(tmp_path, memory):
    policy = _policy(memory)
    rollout = _rollout(policy)  # [2, 3]: every call after the first reads the previous call's W_{t+1}
    final = rollout[:, -1].get(keys.NEXT_FAST_STATE)  # [2]
    with pytest.raises(FastStateSnapshotError, match=r"holds 2 envs: pass index=<env> \(0 \.\. 1\)"):
        snapshot_from_policy_state(final, policy)
    with pytest.raises(FastStateSnapshotError, match=r"batch size \(2, 3\).*rollout\[\.\.\., -1\]"):
        snapshot_from_policy_state(rollout.get(keys.NEXT_FAST_STATE), policy, index=0)
    with pytest.raises(FastStateSnapshotError, match=r"missing \['b1', 'b2', 'w1', 'w2'\], unexpected .*'action'"):
        snapshot_from_policy_state(rollout[:, -1], policy, index=0)

    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(final, policy, index=1, meta={"env": 1}))
    loaded = load_fast_state(path, policy=policy)
    _assert_states_equal(loaded.state, final[1])
    w0 = policy.memory.init_state["w1"].detach()
    assert not torch.allclose(loaded.state.get("w1"), w0)  # three calls of history, not W_0

    # imported over 2 envs, one call continues exactly as from the in-memory state
    batch = loaded.expand(2)
    assert batch.batch_size == torch.Size([2])
    _assert_states_equal(batch[0], final[1])
    _assert_states_equal(batch[1], final[1])
    batch[0].get("w1").add_(1.0)  # each env owns its copy
    _assert_states_equal(batch[1], loaded.state)

    obs = rollout[:, -1].get("next").exclude(keys.FAST_STATE).clone()  # the observation of the next call
    obs.set(keys.IS_INIT, torch.zeros(2, 1, dtype=torch.bool))
    results = []
    for state in (loaded.expand(2), final[1].unsqueeze(0).expand(2).clone()):
        td = obs.clone()
        td.set(keys.FAST_STATE, state)
        policy.noise_generator = torch.Generator().manual_seed(11)
        with torch.no_grad():
            results.append(policy(td))
    assert torch.equal(results[0].get(keys.ACTION), results[1].get(keys.ACTION))
    _assert_states_equal(results[0].get(keys.NEXT_FAST_STATE), results[1].get(keys.NEXT_FAST_STATE))
    assert not torch.equal(results[0].get(keys.NEXT_FAST_STATE)["w1"], loaded.expand(2)["w1"])  # it moved on


def test_another_memory_kind_is_refused_both_ways(tmp_path):
    for written, reader in (("layer_local", "shared"), ("shared", "layer_local")):
        policy = _policy(written)
        path = save_fast_state(tmp_path / written, snapshot_from_policy_state(_random_state(policy), policy))
        with pytest.raises(FastStateSnapshotError, match=f"memory_kind is '{written}', this policy's is '{reader}'"):
            load_fast_state(path, policy=_policy(reader))


def test_another_memory_dim_is_refused_naming_the_field_and_both_shapes(tmp_path):
    policy = _policy("shared")  # tiny: M = 8, Hd = 16
    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(_random_state(policy), policy))
    with pytest.raises(FastStateSnapshotError, match=r"field 'b2' has shape \(8,\); expected \(12,\)"):
        load_fast_state(path, policy=_policy("shared", memory_dim=12))
    # the tensors are checked too, not only the record: a file whose record was edited to match
    record = json.loads((path / snap.RECORD).read_text())
    record["state_shapes"] = {"w1": [12, 16], "b1": [16], "w2": [16, 12], "b2": [12]}
    (path / snap.RECORD).write_text(json.dumps(record))
    wider = _policy("shared", memory_dim=12)
    with pytest.raises(FastStateSnapshotError, match=r"safetensors: field 'b2' has shape \(8,\); expected \(12,\)"):
        load_fast_state(path, policy=wider, strict_config=False, strict_weights=False)


def test_another_config_or_other_weights_are_refused_unless_allowed(tmp_path):
    policy = _policy("shared")
    state = _random_state(policy)
    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(state, policy))
    deeper = _policy("shared", num_blocks=6)  # J = 3: the shared state's shapes are unchanged
    assert deeper.memory.state_shapes() == policy.memory.state_shapes()
    with pytest.raises(FastStateSnapshotError, match=r"policy_config\.expert\.num_blocks: snapshot 4, policy 6"):
        load_fast_state(path, policy=deeper)
    with pytest.raises(FastStateSnapshotError, match=r"memory_fingerprint .* other memory parameters"):
        load_fast_state(path, policy=deeper, strict_config=False)
    _assert_states_equal(load_fast_state(path, policy=deeper, strict_config=False, strict_weights=False).state, state)

    retrained = _policy("shared", seed=1)  # same config, other weights
    with pytest.raises(FastStateSnapshotError, match="strict_weights=False"):
        load_fast_state(path, policy=retrained)
    _assert_states_equal(load_fast_state(path, policy=retrained, strict_weights=False).state, state)


def test_matched_base_has_no_state_to_save_or_load(tmp_path):
    shared = _policy("shared")
    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(_random_state(shared), shared))
    base = _policy("none")
    with pytest.raises(FastStateSnapshotError, match=r"memory_kind='none' .*holds no fast state"):
        snapshot_from_policy_state(_random_state(shared), base)
    with pytest.raises(FastStateSnapshotError, match=r"memory_kind='none' .*holds no fast state"):
        load_fast_state(path, policy=base)


def test_non_finite_or_wrong_dtype_states_are_refused_when_taken_and_when_loaded(tmp_path):
    policy = _policy("shared")
    state = _random_state(policy)
    state.get("b1")[3] = float("nan")
    with pytest.raises(FastStateSnapshotError, match=r"given state: field 'b1' holds 1 non-finite value\(s\) of 16"):
        snapshot_from_policy_state(state, policy)
    with pytest.raises(FastStateSnapshotError, match=r"field 'b1' has dtype torch\.float64; expected torch\.float32"):
        snapshot_from_policy_state(_random_state(policy).apply(lambda x: x.double()), policy)

    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(_random_state(policy), policy))
    tensors = {name: value.clone() for name, value in _random_state(policy).items()}
    tensors["w2"][0, 0] = float("inf")
    _load_refuses(path, policy, tensors, r"state\.safetensors: field 'w2' holds 1 non-finite")


def test_missing_or_extra_fields_in_the_file_are_refused(tmp_path):
    policy = _policy("shared")
    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(_random_state(policy), policy))
    tensors = dict(_random_state(policy).items())
    _load_refuses(path, policy, {**tensors, "w3": torch.zeros(2)}, r"missing \[\], unexpected \['w3'\]")
    del tensors["b2"]
    _load_refuses(path, policy, tensors, r"missing \['b2'\], unexpected \[\]")


def test_damaged_files_and_other_formats_fail_naming_the_file_and_the_problem(tmp_path):
    policy = _policy("shared")
    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(_random_state(policy), policy))
    state_file, record_file = path / snap.STATE_FILE, path / snap.RECORD
    good_state, good_record = state_file.read_bytes(), record_file.read_text()

    state_file.write_bytes(good_state[: len(good_state) // 2])
    with pytest.raises(FastStateSnapshotError, match=r"state\.safetensors is damaged \(truncated or modified\)"):
        load_fast_state(path, policy=policy)
    flipped = bytearray(good_state)
    flipped[-1] ^= 0x01  # one bit of one value: still a valid safetensors file
    state_file.write_bytes(bytes(flipped))
    with pytest.raises(FastStateSnapshotError, match=r"state\.safetensors is damaged"):
        load_fast_state(path, policy=policy)
    state_file.write_bytes(b"\x00" * 12)
    record = json.loads(record_file.read_text())  # sha256 right, but not a usable safetensors payload
    record["state_sha256"] = hashlib.sha256(b"\x00" * 12).hexdigest()
    record_file.write_text(json.dumps(record))
    with pytest.raises(FastStateSnapshotError, match=r"state\.safetensors cannot be read as safetensors"):
        load_fast_state(path, policy=policy)

    state_file.write_bytes(good_state)
    for change, message in (({"format": "recast-rl-checkpoint"}, "format is 'recast-rl-checkpoint', expected "
                                                                  "'recast-rl-fast-state'"),
                            ({"version": 2}, "version 2, this code reads version 1")):
        record_file.write_text(json.dumps({**json.loads(good_record), **change}))
        with pytest.raises(FastStateSnapshotError, match=message):
            load_fast_state(path, policy=policy)
    record_file.write_text(json.dumps({k: v for k, v in json.loads(good_record).items() if k != "meta"}))
    with pytest.raises(FastStateSnapshotError, match=r"entries \['meta'\] are missing"):
        load_fast_state(path, policy=policy)
    record_file.write_text(good_record[:40])
    with pytest.raises(FastStateSnapshotError, match=r"snapshot\.json is not valid JSON"):
        load_fast_state(path, policy=policy)
    record_file.unlink()
    with pytest.raises(FastStateSnapshotError, match=r"snapshot\.json is missing"):
        load_fast_state(path, policy=policy)
    with pytest.raises(FastStateSnapshotError, match="is not a fast-state snapshot directory"):
        load_fast_state(tmp_path / "nowhere", policy=policy)


def test_a_crash_mid_write_leaves_the_previous_snapshot_intact(tmp_path, monkeypatch):
    policy = _policy("shared")
    old_state, new_state = _random_state(policy, seed=1), _random_state(policy, seed=2)
    path = save_fast_state(tmp_path / "snap", snapshot_from_policy_state(old_state, policy, meta={"v": "old"}))
    new = snapshot_from_policy_state(new_state, policy, meta={"v": "new"})

    def crash_writing_the_record(target, text):  # state.safetensors written, then the process dies
        with open(target, "w") as f:
            f.write(text[:20])
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(snap, "write_text_atomic", crash_writing_the_record)
    with pytest.raises(KeyboardInterrupt):
        save_fast_state(path, new)
    monkeypatch.undo()
    loaded = load_fast_state(path, policy=policy)
    _assert_states_equal(loaded.state, old_state)
    assert loaded.meta == {"v": "old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snap"]  # the half-written temp dir was removed

    real_replace = os.replace

    def crash_on_the_final_rename(src, dst):  # the new snapshot's temp dir onto the path fails
        if os.fspath(dst) == os.fspath(path) and ".tmp-" in os.fspath(src):
            raise OSError("disk gone")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_the_final_rename)
    with pytest.raises(OSError, match="disk gone"):
        save_fast_state(path, new)
    monkeypatch.undo()
    # the previous snapshot was put back; nothing temporary is left
    _assert_states_equal(load_fast_state(path, policy=policy).state, old_state)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snap"]

    # a process killed outright leaves a temp dir; loading ignores it and the next save removes it
    stale = tmp_path / ".snap.tmp-deadbeef"
    stale.mkdir()
    (stale / snap.STATE_FILE).write_bytes(b"\x00" * 10)
    _assert_states_equal(load_fast_state(path, policy=policy).state, old_state)
    save_fast_state(path, new)
    loaded = load_fast_state(path, policy=policy)
    _assert_states_equal(loaded.state, new_state)
    assert loaded.meta == {"v": "new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["snap"]


def test_snapshot_construction_checks_its_own_fields():
    policy = _policy("shared")
    good = snapshot_from_policy_state(_random_state(policy), policy)
    fields = {f: getattr(good, f) for f in ("state", "memory_kind", "state_shapes", "policy_config",
                                            "memory_fingerprint", "meta")}
    with pytest.raises(FastStateSnapshotError, match="memory_kind='none' is invalid"):
        snap.FastStateSnapshot(**{**fields, "memory_kind": "none"})
    with pytest.raises(FastStateSnapshotError, match=r"batch size \(1,\): expected an unbatched TensorDict"):
        snap.FastStateSnapshot(**{**fields, "state": good.state.unsqueeze(0)})
    with pytest.raises(FastStateSnapshotError, match="meta must be JSON"):
        snap.FastStateSnapshot(**{**fields, "meta": {"reward": float("nan")}})
    with pytest.raises(FastStateSnapshotError, match="num_envs=0 is invalid"):
        good.expand(0)
