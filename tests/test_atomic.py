import multiprocessing
import stat

import pytest

from recast_rl.core.atomic import write_text_atomic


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


def _write_many(target: str, label: str, times: int) -> None:
    for i in range(times):
        write_text_atomic(target, f"{label} {i} " + label * 4000)  # large enough that a torn write would show


def _is_whole_version(text: str) -> bool:
    label, index, body = text.split(" ", 2)
    return label in ("a", "b") and index.isdigit() and body == label * 4000


def test_two_processes_writing_one_file_leave_whole_versions_and_no_temporary_files(tmp_path):
    target = tmp_path / "record.json"
    write_text_atomic(target, "a 0 " + "a" * 4000)
    context = multiprocessing.get_context("spawn")
    writers = [context.Process(target=_write_many, args=(str(target), label, 300)) for label in ("a", "b")]
    for writer in writers:
        writer.start()
    reads = 0
    while any(writer.is_alive() for writer in writers):
        assert _is_whole_version(target.read_text())
        reads += 1
    for writer in writers:
        writer.join()
        assert writer.exitcode == 0  # a writer whose temporary file was renamed away by the other fails here
    assert reads > 0
    assert _is_whole_version(target.read_text())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]


def test_a_written_file_has_the_permissions_open_would_give_it(tmp_path):
    target = write_text_atomic(tmp_path / "record.json", "x")
    reference = tmp_path / "plain"
    reference.write_text("x")
    assert stat.S_IMODE(target.stat().st_mode) == stat.S_IMODE(reference.stat().st_mode)
