"""A fast-state snapshot record whose entries have the wrong type (an edited
``snapshot.json``: a checksum that is an int, shapes that are no table ...) is refused naming the
entry, its value and the expected form, not with a TypeError from inside the loader."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from recast_rl.evaluation import snapshot as snap
from recast_rl.evaluation.snapshot import FastStateSnapshotError, load_fast_state, save_fast_state
from recast_rl.policy import RecastPolicy

HEX = "a sha256 hex digest \\(64 lowercase hex characters\\)"


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return RecastPolicy.from_preset("tiny", "shared", action_dim=3, proprio_dim=5, task_state_dim=4).eval()


@pytest.mark.parametrize(("entry", "value", "message"), [
    ("state_sha256", 12345, rf"state_sha256=12345 is invalid \(int\): expected {HEX}"),
    ("state_sha256", "abc", rf"state_sha256='abc' is invalid \(str\): expected {HEX}"),
    ("state_sha256", ["00" * 32], rf"state_sha256=\['0+'\] is invalid \(list\): expected {HEX}"),
    ("memory_fingerprint", None, rf"memory_fingerprint=None is invalid \(NoneType\): expected {HEX}"),
    ("memory_kind", 3, r"memory_kind=3 is invalid \(int\): expected a str, one of \['shared', 'layer_local'\]"),
    ("state_shapes", [[1, 2]], r"state_shapes=\[\[1, 2\]\] is invalid \(list\): expected a dict \{field: \[int"),
    ("state_shapes", {"w1": "16x8"}, r"state_shapes=\{'w1': '16x8'\} is invalid \(dict\): expected a dict"),
    ("policy_config", "tiny", r"policy_config='tiny' is invalid \(str\): expected a dict \(PolicyConfig"),
    ("meta", [1], r"meta=\[1\] is invalid \(list\): expected a dict \(free JSON\)"),
], ids=["sha-int", "sha-short", "sha-list", "fingerprint-none", "kind-int", "shapes-list", "shapes-str",
        "config-str", "meta-list"])
def test_a_record_entry_of_the_wrong_type_is_named(tmp_path, policy, entry, value, message):
    state = TensorDict({name: torch.randn(shape) for name, shape in policy.memory.state_shapes().items()}, [])
    path = save_fast_state(tmp_path / "snap", snap.snapshot_from_policy_state(state, policy))
    record = json.loads((path / snap.RECORD).read_text())
    record[entry] = value
    (path / snap.RECORD).write_text(json.dumps(record))
    files = {p.name: p.read_bytes() for p in path.iterdir()}
    with pytest.raises(FastStateSnapshotError, match=r"snapshot\.json: " + message):
        load_fast_state(path, policy=policy)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == files  # nothing written
