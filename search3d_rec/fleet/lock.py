"""One writer at a time per fleet index: an advisory lock on `<index>/index.lock`, held by `index add` and
`index build` (over an existing index) from reading the manifest to its replacement.

The lock is `flock(LOCK_EX)` on the lock file, which also holds the holder's pid (for the message a waiting
writer gives up with). The kernel drops the lock when its holder dies (SIGKILL, power cut), so no stale lock
is ever left. `index build` replaces the whole folder, lock file included: a writer that waited on the old
folder's lock notices that the path now names another file and locks the new one instead. Readers take
no lock: the manifest is replaced atomically and a search opens every file through the folder it read the
manifest from (`FleetIndex.open`), so it sees the old or the new index, never a mix.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from collections.abc import Iterator
from pathlib import Path

from search3d_rec import interrupts
from search3d_rec.errors import InputError

LOCK_FILE = "index.lock"
DEFAULT_WAIT_S = 60.0  # how long a second writer waits before it gives up (exit 2)
POLL_S = 0.05


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        text = ""
    return text if text.isdigit() else "unknown"


@contextlib.contextmanager
def writer_lock(folder: str | os.PathLike, wait_s: float = DEFAULT_WAIT_S) -> Iterator[None]:
    """Hold the index's writer lock for the block; after `wait_s` seconds of another writer holding it,
    an InputError names that writer's process."""
    path = Path(folder) / LOCK_FILE
    deadline = time.monotonic() + max(0.0, float(wait_s))
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as err:
            raise InputError(
                f"{folder}: cannot open the index's lock file ({err.strerror or err}); "
                "the index folder must be writable to change the index"
            ) from None
        try:
            _acquire(fd, folder, wait_s, deadline)
            try:
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, str(os.getpid()).encode(), 0)
                interrupts.pause_point("index-locked")
                yield
                return
            # else the folder was replaced (index build) while we waited: lock the new one
        finally:
            os.close(fd)  # closing the descriptor releases the lock


def _acquire(fd: int, folder, wait_s: float, deadline: float) -> None:
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise InputError(
                    f"{folder}: index is being updated by process {_holder(fd)}; wait for it to "
                    f"finish, or give --lock-wait more than {wait_s:g} seconds"
                ) from None
            time.sleep(POLL_S)
