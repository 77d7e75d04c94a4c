"""Issue 16, the data items: ``collect_demos episodes=0`` (item 13) and LeRobot ``info.json`` files that
are truncated, lack ``features`` or are no JSON object (item 22) are refused naming the field, the
value and the expected form, with nothing written."""

from __future__ import annotations

import json

import pytest

from recast_rl.data.collect import collect_demos
from recast_rl.data.lerobot_import import LeRobotFormatError, import_lerobot_dataset, read_info
from recast_rl.envs.config import load_env_config
from tests.support.recipes import run_recipe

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
        run_recipe("collect_demos", ["env=ButtonSequence", "episodes=0", f"out={out}", "obs_mode=state"])
    assert not out.exists()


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
