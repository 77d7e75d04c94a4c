"""Crash-safe writes (a reader or a resumed run finds the old content or the new, never a mix), and
the checked read of the versioned JSON records written that way."""

from __future__ import annotations

import json
import os
from pathlib import Path


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file's or a directory's entries to disk (a directory after a rename inside it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary sibling, fsync it, rename it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_path(path.parent)
    return path


def read_json_record(file: Path, *, record_format: str, version: int, error: type[Exception], what: str) -> dict:
    """Read a JSON record written by :func:`write_text_atomic`; check its ``format`` and ``version``.

    ``error`` is raised (naming ``file``) for bad JSON, another format or another version; ``what``
    names the record in the bad-JSON message ("the checkpoint record").
    """
    try:
        meta = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{file} is not valid JSON ({e}): {what} is damaged") from e
    if not isinstance(meta, dict) or meta.get("format") != record_format:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise error(f"{file}: format is {got!r}, expected {record_format!r}")
    if meta.get("version") != version:
        raise error(f"{file}: version {meta.get('version')!r}, this code reads version {version}")
    return meta
