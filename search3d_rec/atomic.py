"""Outputs that appear only when complete: written under a temporary name beside the target, renamed
over it at the end, removed if writing fails (a crash never leaves a half-written file under the real name)."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


@contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb", permissions: int | None = None) -> Iterator[IO]:
    """A file (binary by default, `mode="w"` for text) that appears at `path` only when the block completes.

    `permissions` (e.g. 0o644 for a file meant to be shared) is set on the file before it appears;
    None keeps what `open` gives under the process's umask.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, mode) as f:
            yield f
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
