"""One writing process per directory: an exclusive ``flock`` on ``DIR/.lock``.

The lock is the kernel's, so it is released when the holder exits, however it exits (a killed run leaves
no stale lock behind: the ``.lock`` file stays, unlocked). A second process that asks for a held lock is
refused at once with an error naming the directory, instead of waiting or writing beside the first.

    with DirectoryLock(run_dir, "out_dir"):
        ...  # write the run's files
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = ".lock"


class DirectoryLockedError(RuntimeError):
    """Another process holds the directory's lock."""


class DirectoryLock:
    """The writer lock of ``path`` (created with its parents when missing); ``field`` names the option that
    chose the directory, for the error message."""

    def __init__(self, path: str | os.PathLike, field: str = "out_dir") -> None:
        self.path = Path(path)
        self.field = field
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> DirectoryLock:
        """Take the lock or raise :class:`DirectoryLockedError` (a held lock is kept: acquiring twice is a no-op)."""
        if self._fd is not None:
            return self
        self.path.mkdir(parents=True, exist_ok=True)
        lock = self.path / LOCK_NAME
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            os.close(fd)
            raise DirectoryLockedError(
                f"{self.field}={self.path} is being written by another process (it holds {lock}); wait for it to "
                f"finish or choose another {self.field}") from err
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> DirectoryLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
