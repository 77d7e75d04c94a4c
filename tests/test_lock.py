"""One writer per directory (recast_rl/core/lock.py): a second process is refused while the first holds the
lock, and the lock goes with its holder however it exits."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from recast_rl.core.lock import LOCK_NAME, DirectoryLock, DirectoryLockedError

HOLD = textwrap.dedent("""
    import sys, time
    from recast_rl.core.lock import DirectoryLock
    lock = DirectoryLock(sys.argv[1]).acquire()
    print("held", flush=True)
    time.sleep(60)
""")


def test_a_second_process_is_refused_while_the_first_holds_the_lock_and_not_after_it_died(tmp_path):
    target = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(target)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(DirectoryLockedError, match=rf"out_dir={target} is being written by another process"):
            DirectoryLock(target).acquire()
    finally:
        holder.kill()  # no release: the kernel drops the lock with the process
        holder.wait()
    with DirectoryLock(target) as lock:
        assert lock.held and (target / LOCK_NAME).is_file()
    assert not lock.held


def test_a_lock_is_exclusive_within_one_process_too_and_acquiring_twice_keeps_it(tmp_path):
    first = DirectoryLock(tmp_path, "the demo store").acquire()
    assert first.acquire() is first
    with pytest.raises(DirectoryLockedError, match="the demo store="):
        DirectoryLock(tmp_path, "the demo store").acquire()
    first.release()
    DirectoryLock(tmp_path).acquire().release()
