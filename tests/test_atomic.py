import pytest

from recast_rl.atomic import write_text_atomic


def test_write_replaces_the_content_and_leaves_no_temporary_file(tmp_path):
    target = tmp_path / "record.json"
    write_text_atomic(target, "old")
    write_text_atomic(target, "new")
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]


def test_a_failed_write_keeps_the_old_content(tmp_path):
    target = tmp_path / "record.json"
    write_text_atomic(target, "old")
    with pytest.raises(TypeError):
        write_text_atomic(target, b"not text")  # fails while writing the temporary file
    assert target.read_text() == "old"
