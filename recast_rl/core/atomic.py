"""Crash-safe writes (a reader or a resumed run finds the old content or the new, never a mix), and
the checked read of the versioned JSON records written that way."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any

_UMASK = os.umask(0)
os.umask(_UMASK)  # read once at import: os.umask can only be read by setting it


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file's or a directory's entries to disk (a directory after a rename inside it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a uniquely named temporary sibling, fsync it, rename it into place.

    Concurrent writers of the same ``path`` each rename a complete file over it: a reader sees one
    whole version, the last rename wins, and a failed write removes its temporary file.
    """
    path = Path(path)
    # a unique name per write: two processes writing the same file never share a temporary one
    with tempfile.NamedTemporaryFile("w", dir=path.parent, prefix=f".{path.name}.", suffix=".tmp",
                                     delete=False) as f:
        tmp = Path(f.name)
        try:
            os.fchmod(f.fileno(), 0o666 & ~_UMASK)  # as open() would create it, not the temporary file's 0o600
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        except BaseException:
            f.close()
            tmp.unlink(missing_ok=True)
            raise
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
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


def replace_directory(tmp: Path, path: Path) -> None:
    """Move the finished, fsync'ed directory ``tmp`` to ``path``, replacing what is there.

    A directory cannot be renamed over a non-empty one, so an existing ``path`` is moved aside first;
    if the second rename fails it is put back. Only a process killed between the two renames leaves
    the old one as ``.<name>.old-*`` next to it.
    """
    if path.exists():
        aside = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
        os.replace(path, aside)
        try:
            os.replace(tmp, path)
        except BaseException:
            os.replace(aside, path)
            raise
        shutil.rmtree(aside)
    else:
        os.replace(tmp, path)
    fsync_path(path.parent)


def json_differences(prefix: str, saved: Any, current: Any, *, saved_label: str, current_label: str) -> list[str]:
    """``"<dotted key>: <saved_label> <value>, <current_label> <value>"`` for every leaf where a saved JSON
    record and a current value differ (the current one compared as JSON: tuples as lists)."""
    if isinstance(saved, dict) and isinstance(current, dict):
        out = []
        for key in sorted(set(saved) | set(current)):
            out += json_differences(f"{prefix}.{key}", saved.get(key), current.get(key), saved_label=saved_label,
                                    current_label=current_label)
        return out
    current = json.loads(json.dumps(current))
    return [] if saved == current else [f"{prefix}: {saved_label} {saved!r}, {current_label} {current!r}"]
