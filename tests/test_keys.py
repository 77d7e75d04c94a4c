import pytest

from recast_rl import keys


def test_camera_key_nests_under_images():
    assert keys.camera_key("wrist") == ("images", "wrist")


@pytest.mark.parametrize("bad", ["", None, 3])
def test_camera_key_rejects_bad_names(bad):
    with pytest.raises(ValueError, match="camera name"):
        keys.camera_key(bad)


def test_next_fast_state_is_nested_under_next():
    assert keys.NEXT_FAST_STATE == ("next", keys.FAST_STATE)
