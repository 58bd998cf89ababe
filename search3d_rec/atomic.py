"""Outputs that appear only when complete: written under a temporary name beside the target, renamed
over it at the end, removed if writing fails (a crash never leaves a half-written file under the real name).

Temporary names carry this tool's mark and the writing process's id: `.<name>.<pid>.s3drec-<tag>.partial`
(or `.tmp`), where `<tag>` is a hash of the tool's name, `<name>` and `<pid>`. No other program writes such
a name, and a file renamed or copied to another target's name no longer matches its tag, so clean-up of a
killed run's leftovers (`search3d_rec.outputs.remove_stale_partials`) can tell them from a user's files.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

MARK = "s3drec"
_TEMP = re.compile(
    rf"^\.(?P<name>.+)\.(?P<pid>\d+)\.{MARK}-(?P<tag>[0-9a-f]{{10}})\.(?P<kind>partial|tmp)$"
)


def _tag(name: str, pid: int) -> str:
    return hashlib.sha256(f"search3d-rec temporary output\0{name}\0{pid}".encode()).hexdigest()[:10]


def temp_name(path: str | os.PathLike, kind: str = "partial", pid: int | None = None) -> Path:
    """The marked temporary name of `path` while this process (or `pid`) writes it."""
    path = Path(path)
    pid = os.getpid() if pid is None else int(pid)
    return path.with_name(f".{path.name}.{pid}.{MARK}-{_tag(path.name, pid)}.{kind}")


def parse_temp_name(file_name: str) -> tuple[str, int] | None:
    """(target name, writer pid) of a temporary name this tool made; None for any other name."""
    match = _TEMP.match(file_name)
    if not match or match["tag"] != _tag(match["name"], int(match["pid"])):
        return None
    return match["name"], int(match["pid"])


def fsync_file(path: str | os.PathLike) -> None:
    """Flush a finished file's data to the disk before it is renamed into place."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(folder: str | os.PathLike) -> None:
    """Make the renames inside `folder` durable (best effort: some file systems refuse it)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_output(
    path: str | os.PathLike, mode: str = "wb", permissions: int | None = None, durable: bool = False
) -> Iterator[IO]:
    """A file (binary by default, `mode="w"` for text) that appears at `path` only when the block completes.

    `permissions` (e.g. 0o644 for a file meant to be shared) is set on the file before it appears;
    None keeps what `open` gives under the process's umask. `durable`: its data reaches the disk before
    the rename (a manifest, an index's commit point), at the cost of an fsync.
    """
    path = Path(path)
    tmp = temp_name(path, "tmp")
    try:
        with open(tmp, mode) as f:
            yield f
            if durable:
                f.flush()
                os.fsync(f.fileno())
        if permissions is not None:
            os.chmod(tmp, permissions)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """A folder, filled inside the block, that appears at `path` only when the block completes; an existing
    folder there is replaced only then. If the block fails, the temporary folder goes and `path` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        tmp.chmod(0o755)
        yield tmp
        old = path.with_name(f".{path.name}.old-{os.getpid()}") if path.exists() else None
        if old is not None:
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # already renamed when the block completed
