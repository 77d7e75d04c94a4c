import json
import os

import pytest
import torch

from recast_rl import keys
from recast_rl.data import DemoStore, SchemaError, StoreCorruptedError, StoreMismatchError, StoreNotFoundError
from recast_rl.data.demo_store import METADATA


def test_round_trip_multi_task_with_instruction_text(filled_store, store_path, make_episode):
    filled_store.close()
    store = DemoStore.open(store_path)
    assert store.chunk_size == 4 and store.num_episodes == 4 and len(store) == 5 + 12 + 3 + 30
    assert [(t.name, t.num_episodes, t.next_seed) for t in store.tasks] == [("B", 2, 13), ("A", 2, 14)]
    assert store.instructions == ["instruction 0", "instruction 1"]
    assert [e.length for e in store.episodes()] == [5, 12, 3, 30]
    assert [e.success for e in store.episodes()] == [True, True, False, True]
    ep = store.episode(3)
    assert ep[keys.INSTRUCTION] == "instruction 1"
    assert torch.equal(ep[keys.PROPRIO], make_episode(30, tag=300.0)[keys.PROPRIO])
    assert torch.equal(ep[keys.camera_key("base")], make_episode(30)[keys.camera_key("base")])
    assert (ep[keys.TASK_ID] == store.task_id("A")).all() and (ep[keys.EPISODE] == 3).all()
    assert ep[keys.IS_INIT][:, 0].tolist() == [True] + [False] * 29
    assert ep[keys.FRAME_INDEX].tolist() == list(range(30))
    sample = store.replay_buffer(batch_size=64).sample()
    texts = sample.get(keys.INSTRUCTION).tolist()
    assert texts == [f"instruction {i}" for i in (sample[keys.TASK_ID] == store.task_id("A")).long().tolist()]


def test_grows_past_initial_capacity(filled_store):
    assert filled_store.capacity >= len(filled_store) == 50  # created with capacity 8 (raised to 1024)
    n = filled_store.capacity
    filled_store.add_episode(_episode_like(filled_store, n + 7), task="A", instruction="long", durable=False)
    assert filled_store.capacity >= 50 + n + 7
    reopened = DemoStore.open(filled_store.path)
    assert reopened.episodes()[-1].length == n + 7


def _episode_like(store, length):
    from tensordict import TensorDict

    return TensorDict({s.key: torch.zeros(length, *s.shape, dtype=s.dtype) for s in store.schema}, [length])


def test_open_with_other_chunk_size_names_both(filled_store, store_path):
    with pytest.raises(StoreMismatchError, match=r"H=4, requested H=8"):
        DemoStore.open(store_path, chunk_size=8)


def test_open_with_other_schema_names_the_field(filled_store, store_path, schema):
    schema[keys.PROPRIO] = ((4,), torch.float32)
    with pytest.raises(StoreMismatchError, match=r"field proprio: store has \[3\] float32, given \[4\] float32"):
        DemoStore.open(store_path, schema=schema)
    del schema[keys.TASK_STATE]
    with pytest.raises(StoreMismatchError, match="task_state: in the store"):
        DemoStore.open(store_path, schema=schema)


def test_open_or_create_refuses_another_schema(filled_store, store_path, schema):
    filled_store.close()
    schema[keys.ACTION] = ((3,), torch.float32)
    with pytest.raises(StoreMismatchError, match="field action"):
        DemoStore.open_or_create(store_path, 4, schema)


def test_episode_with_wrong_fields_is_rejected(filled_store, make_episode):
    ep = make_episode(4)
    ep[keys.PROPRIO] = ep[keys.PROPRIO].double()
    with pytest.raises(
        SchemaError, match=r"field proprio: received \[3\] torch.float64 per frame, expected \[3\] float32"
    ):
        filled_store.add_episode(ep, task="A", instruction="x")
    ep = make_episode(4)
    ep["velocity"] = torch.zeros(4, 3)
    with pytest.raises(SchemaError, match=r"unexpected \['velocity'\]"):
        filled_store.add_episode(ep, task="A", instruction="x")
    ep = make_episode(4)
    ep[keys.ACTION][2, 1] = float("nan")
    with pytest.raises(SchemaError, match="field action: non-finite value at frame 2 of 4"):
        filled_store.add_episode(ep, task="A", instruction="x")
    ep = make_episode(4).exclude(keys.TASK_STATE)
    with pytest.raises(SchemaError, match=r"missing \['task_state'\]"):
        filled_store.add_episode(ep, task="A", instruction="x")
    assert filled_store.num_episodes == 4  # nothing was committed


def test_read_only_store_refuses_writes(filled_store, store_path, make_episode):
    filled_store.close()
    with pytest.raises(RuntimeError, match="read-only"):
        DemoStore.open(store_path).add_episode(make_episode(3), task="A", instruction="x")


def test_second_writer_is_refused(filled_store, store_path):
    with pytest.raises(RuntimeError, match="being written by another process"):
        DemoStore.open(store_path, writable=True)


def test_bad_json_is_reported(filled_store, store_path):
    (store_path / METADATA).write_text('{"format": "recast-rl-demo-st')
    with pytest.raises(StoreCorruptedError, match=r"metadata\.json is not valid JSON"):
        DemoStore.open(store_path)


def test_missing_metadata_is_reported(tmp_path):
    with pytest.raises(StoreNotFoundError, match=r"metadata\.json does not exist") as err:
        DemoStore.open(tmp_path)
    assert not isinstance(err.value, StoreCorruptedError)  # missing, not damaged


def test_a_missing_store_path_is_not_found_not_corrupted(tmp_path):
    with pytest.raises(StoreNotFoundError, match=r"no demo store at .*nope: the path does not exist") as err:
        DemoStore.open(tmp_path / "nope")
    assert isinstance(err.value, FileNotFoundError) and not isinstance(err.value, StoreCorruptedError)
    assert not (tmp_path / "nope").exists()  # opening did not create it


def _edit_meta(store_path, **changes):
    meta = json.loads((store_path / METADATA).read_text())
    meta.update(changes)
    (store_path / METADATA).write_text(json.dumps(meta))


def test_missing_data_file_is_reported(filled_store, store_path):
    os.remove(store_path / "frames" / "proprio.memmap")
    with pytest.raises(StoreCorruptedError, match=r"field proprio: data file .*proprio.memmap is missing"):
        DemoStore.open(store_path)


def test_short_data_file_is_reported(filled_store, store_path):
    file = store_path / "frames" / "images" / "base.memmap"
    os.truncate(file, 100)
    with pytest.raises(StoreCorruptedError, match=r"field images/base: .* holds 100 bytes, expected \d+"):
        DemoStore.open(store_path)


def test_row_count_mismatch_is_reported(filled_store, store_path):
    _edit_meta(store_path, num_rows=49)  # cuts the last episode short
    with pytest.raises(
        StoreCorruptedError, match=r"row count mismatch: metadata num_rows=49 .* rows 20..49, .* rows 20..50"
    ):
        DemoStore.open(store_path)


def test_rows_past_capacity_are_reported(filled_store, store_path):
    _edit_meta(store_path, num_rows=10**9)
    with pytest.raises(StoreCorruptedError, match=r"num_rows=1000000000 outside \[0, capacity="):
        DemoStore.open(store_path)


def test_task_counts_must_add_up(filled_store, store_path):
    _edit_meta(store_path, num_episodes=3)
    with pytest.raises(StoreCorruptedError, match="sum to 4, num_episodes=3"):
        DemoStore.open(store_path)


def test_damaged_bookkeeping_column_is_reported(filled_store, store_path):
    filled_store._frames.get(keys.FRAME_INDEX)[7] = 99
    with pytest.raises(StoreCorruptedError, match="row 7 has frame_index 99, expected 2"):
        DemoStore.open(store_path)


def test_half_written_episode_is_invisible_and_overwritten(filled_store, store_path, make_episode):
    # simulate a crash after the data of episode 4 was written but before its commit
    rows = slice(50, 60)
    filled_store._frames.get(keys.PROPRIO)[rows] = 7.0
    filled_store._frames.get(keys.EPISODE)[rows] = 4
    filled_store.close()
    store = DemoStore.open(store_path, writable=True)
    assert store.num_episodes == 4 and len(store) == 50
    assert store.replay_buffer(batch_size=256).sample()[keys.EPISODE].max() == 3
    store.add_episode(make_episode(6, tag=1.0), task="A", instruction="x")
    assert torch.equal(store.episode(4)[keys.PROPRIO], make_episode(6, tag=1.0)[keys.PROPRIO])
    store.close()
    assert DemoStore.open(store_path).num_episodes == 5


def test_create_refuses_a_non_empty_directory(filled_store, store_path, schema):
    with pytest.raises(FileExistsError, match="not empty"):
        DemoStore.create(store_path, 4, schema)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({keys.ACTION: None}, "needs an 'action' field"),
        ({keys.IS_INIT: ((1,), torch.bool)}, "computed by the store"),
        ({keys.ACTION: ((2, 2), torch.float32)}, "shape \\[d_a\\]"),
    ],
)
def test_bad_schemas_are_rejected(tmp_path, schema, change, match):
    for k, v in change.items():
        if v is None:
            del schema[k]
        else:
            schema[k] = v
    with pytest.raises(SchemaError, match=match):
        DemoStore.create(tmp_path / "s", 4, schema)


def test_split_is_stratified_reproducible_and_disjoint(store_path, make_episode, schema):
    with DemoStore.create(store_path, 2, schema) as store:
        for e in range(20):
            store.add_episode(make_episode(3), task=f"task{e % 2}", instruction="x", durable=False)
        split = store.split_episodes(0.2, seed=3)
        again = store.split_episodes(0.2, seed=3)
        assert torch.equal(split.val, again.val) and torch.equal(split.train, again.train)
        assert set(split.train.tolist()) | set(split.val.tolist()) == set(range(20))
        assert not set(split.train.tolist()) & set(split.val.tolist())
        assert sorted(e % 2 for e in split.val.tolist()) == [0, 0, 1, 1]
        assert not torch.equal(store.split_episodes(0.2, seed=4).val, split.val)
        with pytest.raises(ValueError, match=r"val_fraction must lie in \[0, 1\), got 1.0"):
            store.split_episodes(1.0)
