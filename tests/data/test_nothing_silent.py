"""Nothing silent in the data layer: ``collect_demos episodes=0`` and LeRobot ``info.json`` files that
are truncated, lack ``features`` or are no JSON object are refused naming the field, the
value and the expected form, with nothing written. A store whose metadata and data disagree (a field's
file of another size, rows or tasks edited) is refused on open; a non-finite value in any float field
is refused when statistics are computed; ``collect_demos chunk_size=4`` into a new store while the env's
H is 8 is refused; the ``pad_to`` overrides docs/data.md shows compose."""

from __future__ import annotations

import json
import logging
import os
import re

import pytest
import torch

from recast_rl import keys
from recast_rl.collection.demos import collect_demos
from recast_rl.data import DemoStore, normalization_stats
from recast_rl.data.demo_store import METADATA, StoreCorruptedError
from recast_rl.data.lerobot_import import LeRobotFormatError, import_lerobot_dataset, read_info
from recast_rl.envs.config import load_env_config
from tests.support.recipes import RECIPES, run_recipe

GOOD_INFO = {
    "codebase_version": "v3.0",
    "fps": 30,
    "features": {"observation.state": {"dtype": "float32", "shape": [6]}, "action": {"dtype": "float32"}},
}


@pytest.mark.parametrize("episodes", [0, -1, 2.5, True])
def test_collect_demos_refuses_no_episodes_before_anything_is_written(tmp_path, episodes):
    out = tmp_path / "store"
    cfg = load_env_config("ButtonSequence", {"obs_mode": "state"})
    with pytest.raises(ValueError, match=rf"episodes={episodes!r} is invalid: expected an int >= 1 \(stored "
                                         r"episodes per env config\)"):
        collect_demos(out, [cfg], episodes)
    assert not out.exists()


def test_the_recipe_refuses_episodes_0(tmp_path):
    out = tmp_path / "store"
    with pytest.raises(ValueError, match=r"episodes=0 is invalid: expected an int >= 1"):
        run_recipe("collect_demos", ["env=ButtonSequence", "episodes=0", f"out_dir={out}", "obs_mode=state"])
    assert not out.exists()


@pytest.mark.parametrize(("overrides", "match"), [
    (["keep_failures=no"], r"keep_failures='no' is invalid: expected true or false"),  # a truthy str stored failures
    (["seed=-1"], r"seed=-1 is invalid: expected an int >= 0 \(the first reset seed"),
    (["max_attempts=0"], r"max_attempts=0 is invalid: expected an int >= 1 \(episodes tried per env; null: 10 x "
                         r"episodes\) or null"),
], ids=["keep_failures-str", "seed-negative", "max_attempts-0"])
def test_the_recipe_refuses_bad_options_before_it_simulates(tmp_path, overrides, match):
    out = tmp_path / "store"
    with pytest.raises(ValueError, match=match):
        run_recipe("collect_demos", ["env=ButtonSequence", "episodes=1", f"out_dir={out}", "obs_mode=state",
                                     *overrides])
    assert not out.exists()


def test_collect_demos_refuses_max_attempts_0_before_the_expert_runs(tmp_path, monkeypatch):
    """It blamed the expert's success rate although no episode ran."""
    from recast_rl.collection import demos

    monkeypatch.setattr(demos, "run_expert_episode", lambda *a, **k: pytest.fail("the expert ran"))
    out = tmp_path / "store"
    with pytest.raises(ValueError, match=r"max_attempts=0 is invalid: expected an int >= 1 \(expert episodes per env "
                                         r"config in this call\) or null"):
        collect_demos(out, [load_env_config("ButtonSequence", {"obs_mode": "state"})], 1, max_attempts=0)
    assert not out.exists()


def test_a_store_path_that_is_a_file_is_refused_before_an_episode_runs(tmp_path):
    out = tmp_path / "store"
    out.write_text("not a store")
    with pytest.raises(ValueError, match=rf"out_dir='{out}' is invalid: expected a directory \(the demo store\)"):
        collect_demos(out, [load_env_config("ButtonSequence", {"obs_mode": "state"})], 1)
    assert out.read_text() == "not a store"


def _write_info(root, text: str) -> None:
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(text)


@pytest.mark.parametrize(("text", "message"), [
    (json.dumps(GOOD_INFO)[:50], r"info\.json is not valid JSON \(.*\): expected LeRobot's info\.json object "
                                 r"\(truncated or damaged\?\)"),
    ("", r"info\.json is not valid JSON"),
    (json.dumps([GOOD_INFO]), r"info\.json holds a JSON list; expected an object with codebase_version, fps and "
                              r"features"),
    (json.dumps("v3.0"), r"info\.json holds a JSON str; expected an object"),
    (json.dumps({k: v for k, v in GOOD_INFO.items() if k != "features"}),
     r"info\.json: features=None is invalid: expected a non-empty object \{feature name: \{dtype, shape, \.\.\.\}\}"),
    (json.dumps({**GOOD_INFO, "features": ["action"]}), r"features=\['action'\] is invalid: expected a non-empty"),
    (json.dumps({**GOOD_INFO, "features": {}}), r"features=\{\} is invalid"),
    (json.dumps({**GOOD_INFO, "features": {"action": "float32"}}),
     r"features \['action'\] are invalid: expected an object with a 'dtype' each, got \['float32'\]"),
], ids=["truncated", "empty", "list", "str", "no-features", "features-list", "features-empty", "feature-no-dtype"])
def test_a_bad_info_json_is_a_lerobot_format_error(tmp_path, text, message):
    root = tmp_path / "dataset"
    _write_info(root, text)
    with pytest.raises(LeRobotFormatError, match=message):
        read_info(root)
    store = tmp_path / "store"
    with pytest.raises(LeRobotFormatError, match=message):
        import_lerobot_dataset(root, store, chunk_size=4)
    assert not store.exists()


def test_a_good_info_json_reads(tmp_path):
    _write_info(tmp_path / "dataset", json.dumps(GOOD_INFO))
    assert read_info(tmp_path / "dataset") == GOOD_INFO


# --- the store's metadata against its data ---------------------------------------------------------
def _edit_meta(store_path, edit) -> None:
    meta = json.loads((store_path / METADATA).read_text())
    edit(meta)
    (store_path / METADATA).write_text(json.dumps(meta))


def _contents(store_path) -> dict:
    return {str(p.relative_to(store_path)): p.read_bytes() for p in sorted(store_path.rglob("*")) if p.is_file()}


def _shape(key: str, shape: list[int]):
    def edit(meta: dict) -> None:
        next(f for f in meta["fields"] if f["key"] == [key])["shape"] = shape
    return edit


def _dtype(key: str, dtype: str):
    def edit(meta: dict) -> None:
        next(f for f in meta["fields"] if f["key"] == [key])["dtype"] = dtype
    return edit


def _cut_last_episode(meta: dict) -> None:  # num_rows and last_episode_rows edited down together
    meta["num_rows"] -= 2
    meta["last_episode_rows"][1] -= 2


def _swap_task_counts(meta: dict) -> None:  # tasks A and B hold 2 episodes each; make it 3 + 1
    meta["tasks"][0]["num_episodes"] += 1
    meta["tasks"][1]["num_episodes"] -= 1


@pytest.mark.parametrize(("edit", "message"), [
    (_shape("proprio", [2]), r"field proprio: data file .*proprio\.memmap holds 12288 bytes, expected 8192 exactly "
                             r"\(capacity 1024 rows x 8 bytes of shape \[2\] torch\.float32\): the recorded shape or "
                             r"dtype is not the data's"),
    (_shape("task_state", [4]), r"field task_state: .* holds 8192 bytes, expected 16384 exactly .*: truncated, or the "
                                r"recorded shape or dtype is not the data's"),
    (_dtype("action", "float64"), r"field action: .* holds 8192 bytes, expected 16384 exactly \(capacity 1024 rows x "
                                  r"16 bytes of shape \[2\] torch\.float64\)"),
    (_cut_last_episode, r"row 45 \(episode 3, frame 25\) has 4 valid action-chunk steps, expected 3: episode 3 was "
                        r"stored with another length than the metadata's rows give it \(28; num_rows=48, "
                        r"last_episode_rows=\[20, 48\]\): was the metadata edited\?"),
    (_swap_task_counts, r"the episodes' task ids count \{0: 2, 1: 2\} episodes per task \(ids \[0, 1\]\), the "
                        r"metadata's tasks say \{0: 3, 1: 1\}"),
], ids=["shape-smaller", "shape-larger", "dtype-wider", "rows-cut", "task-counts"])
def test_a_store_whose_metadata_disagrees_with_its_data_is_refused_on_open(filled_store, store_path, edit, message):
    _edit_meta(store_path, edit)
    before = _contents(store_path)
    with pytest.raises(StoreCorruptedError, match=message):
        DemoStore.open(store_path)
    assert _contents(store_path) == before  # nothing written


def test_an_interrupted_growth_still_opens(filled_store, store_path, caplog):
    """_grow truncates the files in field order, then commits: a kill between leaves a leading run of
    files at the new capacity. That store is intact (the extra rows are unused) and opens with a warning."""
    first = [s for s in filled_store._all_fields][:2]
    for spec in first:
        os.truncate(store_path / "frames" / f"{spec.key if isinstance(spec.key, str) else '/'.join(spec.key)}.memmap",
                    2048 * spec.row_bytes)
    with caplog.at_level(logging.WARNING, logger="recast_rl.data.demo_store"):
        store = DemoStore.open(store_path)
    assert store.num_episodes == 4
    assert "some data files already hold 2048 rows, the metadata says capacity 1024" in caplog.text


# --- non-finite values found when statistics are computed ------------------------------------------
@pytest.mark.parametrize("key", [keys.TASK_STATE, keys.PROPRIO])
def test_a_non_finite_observation_is_refused_when_statistics_are_computed(filled_store, store_path, key):
    """The NaN used to surface only as a MemoryDivergenceError at validation. Every float field of the
    selected episodes is checked, also one not asked for (here only the action's statistics are)."""
    filled_store._frames.get(key)[10, 1] = float("nan")  # episode 1 (rows 5..16), frame 5
    before = _contents(store_path)
    message = (rf"field {key} of .* holds 1 non-finite values in episode 1, the first at frame 5 \(row 10; "
               r"e\.g\. nan\); "
               r"expected finite values: the store's data is damaged")
    with pytest.raises(StoreCorruptedError, match=message):
        normalization_stats(filled_store, [keys.ACTION])
    with pytest.raises(StoreCorruptedError, match=message):
        normalization_stats(DemoStore.open(store_path))
    normalization_stats(filled_store, episodes=[0, 2, 3])  # the other episodes are finite
    assert _contents(store_path) == before
    assert torch.isnan(filled_store._frames.get(key)[10, 1])


# --- a store's H must be its env's ----------------------------------------------------------------
def test_collect_demos_refuses_another_H_than_the_envs_before_anything_is_written(tmp_path):
    out = tmp_path / "store"
    cfg = load_env_config("ButtonSequence", {"obs_mode": "state"})  # H = 8
    message = (r"chunk_size=4 is invalid: expected null or the env configs' chunk_size 8 \(\{'ButtonSequence': 8\}\): "
               r"the store's action chunks are the env's policy calls")
    with pytest.raises(ValueError, match=message):
        collect_demos(out, [cfg], 1, chunk_size=4)
    assert not out.exists()
    with pytest.raises(ValueError, match=message):
        run_recipe("collect_demos", ["env=ButtonSequence", "episodes=1", f"out_dir={out}", "obs_mode=state",
                                     "chunk_size=4"])
    assert not out.exists()
    other = load_env_config("PickCube", {"obs_mode": "state", "chunk_size": 4})
    with pytest.raises(ValueError, match=r"env configs disagree on chunk_size \{'ButtonSequence': 8, 'PickCube': 4\}; "
                                         r"expected one H for the store"):
        collect_demos(out, [cfg, other], 1, chunk_size=8)
    assert not out.exists()


# --- the pad_to forms docs/data.md documents compose in Hydra -------------------------------------
def test_the_documented_pad_to_overrides_compose():
    """``pad_to='{task_state: 32}'`` (the old docs) fails in Hydra; every form docs/data.md shows now works."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import ConfigCompositionException
    from omegaconf import OmegaConf

    docs = (RECIPES.parent / "docs" / "data.md").read_text()
    forms = sorted(set(re.findall(r"`('?\+{1,2}pad_to[^`]*)`", docs)))
    assert forms == ["'++pad_to={task_state: 32}'", "+pad_to.task_state=32"]
    with initialize_config_dir(config_dir=str(RECIPES / "configs"), version_base=None):
        for form in forms:
            cfg = compose("collect_demos", overrides=["env=PickCube", "out_dir=x", form.strip("'")])
            assert OmegaConf.to_container(cfg.pad_to) == {"task_state": 32}
        with pytest.raises(ConfigCompositionException, match="Could not override 'pad_to'"):
            compose("collect_demos", overrides=["env=PickCube", "out_dir=x", "pad_to={task_state: 32}"])
    assert "`pad_to='{task_state: 32}'`" in docs  # named as the form that fails, next to why


# --- store creation: interrupted, concurrent ------------------------------------------------------------
_CREATE_SCHEMA = {keys.PROPRIO: ((3,), torch.float32), keys.ACTION: ((2,), torch.float32)}


def test_an_interrupted_store_creation_is_cleaned_up_by_the_next_one(tmp_path, monkeypatch, caplog):
    """A creation that died before its metadata.json (e.g. "File too large") left frames/ only; the rerun said
    "the directory is not empty". Files that hold no data are an uncommitted creation: removed, with a warning."""
    from recast_rl.data import demo_store

    path = tmp_path / "store"

    def too_large(*args, **kwargs):
        raise OSError(27, "File too large")

    monkeypatch.setattr(demo_store, "_write_json_atomic", too_large)
    with pytest.raises(OSError, match="File too large"):
        DemoStore.create(path, 4, _CREATE_SCHEMA)
    assert (path / "frames").is_dir() and not (path / METADATA).exists()
    monkeypatch.undo()
    with caplog.at_level(logging.WARNING, logger="recast_rl.data.demo_store"):
        DemoStore.create(path, 4, _CREATE_SCHEMA).close()
    assert "removing what an interrupted store creation left" in caplog.text
    assert DemoStore.open(path).num_episodes == 0


def test_leftover_frames_that_hold_data_are_refused_and_kept(tmp_path):
    path = tmp_path / "store"
    DemoStore.create(path, 4, _CREATE_SCHEMA).close()
    (path / "frames" / "proprio.memmap").write_bytes(b"\1" * 8192)  # data written, then metadata.json lost
    (path / METADATA).unlink()
    with pytest.raises(FileExistsError, match=r"the directory is not empty \(it holds \['frames'\], no metadata\.json"
                                              r"\) and its frames/ files hold data: an interrupted creation or a "
                                              r"damaged store .* nothing was removed"):
        DemoStore.create(path, 4, _CREATE_SCHEMA)
    assert (path / "frames" / "proprio.memmap").stat().st_size == 8192


def test_two_creations_of_one_new_store_at_once_get_the_lock_message(tmp_path):
    """Both saw no store; one wrote frames/ while the other checked the directory: "the directory is not empty".
    The writer lock is now taken before the directory is looked at, so the second always gets the lock message."""
    import threading

    from recast_rl.core.lock import DirectoryLockedError

    for attempt in range(20):
        path = tmp_path / f"store{attempt}"
        start, done = threading.Barrier(2), threading.Barrier(2)
        outcomes: list[object] = []

        def create(path=path, start=start, done=done, outcomes=outcomes) -> None:
            start.wait()
            try:
                store = DemoStore.create(path, 4, _CREATE_SCHEMA, capacity=1024)
                outcomes.append("created")
                done.wait()  # hold the store open until the other creation returned
                store.close()
            except Exception as err:
                outcomes.append(err)
                done.wait()

        threads = [threading.Thread(target=create) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        errors = [o for o in outcomes if o != "created"]
        assert outcomes.count("created") == 1 and len(errors) == 1, outcomes
        assert isinstance(errors[0], DirectoryLockedError), errors[0]
        assert "is being written by another process" in str(errors[0])
