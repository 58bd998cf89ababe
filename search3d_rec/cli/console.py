"""What the CLI says on stderr: one printable line per error, warnings said once, global flags anywhere.

With `--quiet` the warnings of a command are held back and printed (each distinct one once) only when
the command succeeds; when it fails, its single error line says what went wrong and the warnings that led
there are not repeated. Without `--quiet` warnings appear as they happen.
"""

from __future__ import annotations

import errno
import logging
import os
import re
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from search3d_rec.outputs import printable

GLOBAL_FLAGS = ("--quiet", "--debug")
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def global_flags_first(argv: list[str]) -> list[str]:
    """`--quiet`/`--debug` are accepted after the subcommand too (moved in front of it for argparse)."""
    end = argv.index("--") if "--" in argv else len(argv)
    flags = [a for a in argv[:end] if a in GLOBAL_FLAGS]
    return flags + [a for a in argv[:end] if a not in GLOBAL_FLAGS] + argv[end:]


def one_line(text: str, limit: int = 270) -> str:
    """One printable line: ANSI colour codes dropped, control characters escaped, long text shortened."""
    return printable(" ".join(_ANSI.sub("", str(text)).split()), limit)


def configure_logging(debug: bool, quiet: bool) -> None:
    """INFO for the tool (WARNING with --quiet); Python warnings (numpy, torch) only with --debug."""
    logging.basicConfig(level=logging.INFO if debug else logging.WARNING, format="%(levelname)s: %(message)s")
    logging.getLogger("search3d_rec").setLevel(logging.WARNING if quiet else logging.INFO)
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.INFO if debug else logging.CRITICAL)


class _Held(logging.Handler):
    """Collects warning lines instead of printing them."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        line = f"{record.levelname}: {one_line(record.getMessage())}"
        if line not in self.lines:
            self.lines.append(line)


@contextmanager
def held_warnings(enabled: bool) -> Iterator[None]:
    """With `enabled`, warnings are printed after the block only if it completes (see the module doc)."""
    if not enabled:
        yield
        return
    root = logging.getLogger()
    held = _Held()
    saved = list(root.handlers)
    for handler in saved:
        root.removeHandler(handler)
    root.addHandler(held)
    try:
        yield
    except BaseException:
        held.lines.clear()
        raise
    finally:
        root.removeHandler(held)
        for handler in saved:
            root.addHandler(handler)
        for line in held.lines:
            print(line, file=sys.stderr)


# ---------------------------------------------------------------------------------------------- failures

# errno values that are the environment's fault, not the input's: exit 3 (see search3d_rec.cli)
ENVIRONMENT_ERRNOS = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large for the file system",
    errno.EROFS: "the file system is read-only",
    errno.EIO: "input/output error (a failing disk or a lost network mount)",
    errno.EPIPE: "the reader closed the pipe",
    errno.ESTALE: "stale file handle (a network mount went away)",
}
# errno values that name a path the user gave (or that vanished): exit 2
PATH_ERRNOS = {errno.EACCES, errno.EPERM, errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.ELOOP}


def os_error_line(err: OSError, done: str) -> tuple[int, str] | None:
    """(exit code, message) for an OSError a user can act on; None for one that is an internal error.
    `done` says what happened to the outputs ("no output was replaced")."""
    where = f" {printable(str(err.filename), 160)}" if err.filename else ""
    if err.errno in ENVIRONMENT_ERRNOS:
        what = ENVIRONMENT_ERRNOS[err.errno]
        return 3, f"{what} while writing{where}; free space or choose another output folder, then rerun; {done}"
    if err.errno in PATH_ERRNOS and err.filename:
        hint = (
            "check its permissions (inputs must be readable, output folders writable)"
            if err.errno in (errno.EACCES, errno.EPERM)
            else "check the path"
        )
        return 2, f"cannot use{where}: {err.strerror or err}; {hint}"
    return None


class StdoutFailed(Exception):
    """Standard output could not be written: closed by its reader (`| head`), a full disk, /dev/full."""

    def __init__(self, err: OSError) -> None:
        why = ENVIRONMENT_ERRNOS.get(err.errno) or err.strerror or str(err)
        super().__init__(f"cannot write to standard output ({why})")
        self.errno = err.errno


class _GuardedStdout:
    """sys.stdout whose write errors become `StdoutFailed` (told apart from the outputs' own errors)."""

    def __init__(self, inner) -> None:
        self._inner = inner

    def write(self, text: str) -> int:
        try:
            return self._inner.write(text)
        except OSError as err:
            raise StdoutFailed(err) from None

    def flush(self) -> None:
        try:
            self._inner.flush()
        except OSError as err:
            raise StdoutFailed(err) from None

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


@contextmanager
def guarded_stdout() -> Iterator[None]:
    """While active, a failing standard output raises `StdoutFailed`; when it failed, file descriptor 1 is
    pointed at /dev/null afterwards, so that the interpreter's own last flush cannot print a traceback."""
    real = sys.stdout
    try:
        is_fd1 = real is not None and real.fileno() == 1
    except (AttributeError, OSError, ValueError):
        is_fd1 = False
    if not is_fd1:
        yield
        return
    sys.stdout = _GuardedStdout(real)
    failed = False
    try:
        yield
    except StdoutFailed:
        failed = True
        raise
    finally:
        sys.stdout = real
        try:
            real.flush()
        except OSError:
            failed = True
        if failed:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.close(devnull)


def flush_stdout() -> None:
    """Flush standard output now (a closed pipe is reported before any output is committed)."""
    sys.stdout.flush()
