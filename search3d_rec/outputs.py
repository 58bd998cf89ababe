"""Output safety for every command: outputs are resolved and checked before any work, written under a
temporary name beside the target and renamed into place only when the whole command has succeeded.

`OutputPlan` refuses (InputError, exit 2):
* an output that is one of the inputs — by path, through a symlink, or as a hard link of an input file
  (the same `(st_dev, st_ino)`); an output inside an input folder (even a new name: writing there would
  change the input, and a loader might read it next time);
* two outputs that name the same file;
* an existing target that is not a regular file: a directory, a character or block device (`/dev/null`
  included), a FIFO or a socket — replacing it would destroy it, writing into it is no file;
* a target that cannot be created: the temporary `.<name>.<pid>.s3drec-<tag>.partial` file
  (`search3d_rec.atomic.temp_name`) is created in the target folder up front, so an unwritable or
  impossible path fails in milliseconds, not after the pipeline.

An existing output is never touched before its replacement is complete; `commit()` renames all of a
command's outputs inside `search3d_rec.interrupts.committing()`, so a signal can come before the commit
(nothing replaced, exit 130/143) or after it has begun (everything replaced, exit 0), never in between.
On failure or interruption every temporary file (and any folder the plan created) is removed. Temporary
files of processes that are no longer running (a SIGKILL, a power cut) are removed the next time a command
writes into that folder, with one warning saying so — only names this tool made (`parse_temp_name`),
regular files owned by this user.
"""

from __future__ import annotations

import logging
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from search3d_rec import interrupts
from search3d_rec.atomic import fsync_dir, fsync_file, parse_temp_name, temp_name
from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

_NOT_A_FILE = (
    (stat.S_ISDIR, "an existing directory"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISSOCK, "a socket"),
)


def partial_name(path: str | os.PathLike, pid: int | None = None) -> Path:
    """The temporary name of an output while it is being written (see `search3d_rec.atomic.temp_name`)."""
    return temp_name(path, "partial", pid)


def pid_alive(pid: int) -> bool:
    """True when a process with this id exists (it may belong to another user)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_partials(folder: str | os.PathLike) -> list[Path]:
    """Remove temporary outputs in `folder` that this tool made for a process that is gone: the name
    parses as this tool's (`parse_temp_name`: mark and tag), the pid is not running, and the entry is a
    regular file (not a link) owned by this user. Returns what was removed."""
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        parsed = parse_temp_name(entry.name)
        if parsed is None or parsed[1] == os.getpid() or pid_alive(parsed[1]):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
            if stat.S_ISREG(st.st_mode) and st.st_uid == os.geteuid():
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:
            continue
    if removed:
        names = ", ".join(p.name for p in removed[:3]) + (", ..." if len(removed) > 3 else "")
        log.warning(
            "removed %d stale partial output(s) of interrupted runs in %s: %s", len(removed), folder, names
        )
    return removed


def _real(path: str | os.PathLike) -> Path:
    return Path(os.path.realpath(os.path.expanduser(str(path))))


def _is_within(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def _stat(path: Path, flag: str, value) -> os.stat_result | None:
    """os.stat of an output target (None: it does not exist yet); an unreachable one is refused."""
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as err:
        raise InputError(
            f"{flag} {_shown(value)} cannot be written ({err.strerror or err}); choose a writable {flag}"
        ) from None


def not_a_file(st: os.stat_result | None) -> str | None:
    """What an existing output target is when it is not a regular file ("a FIFO (named pipe)", ...)."""
    if st is None:
        return None
    return next((what for test, what in _NOT_A_FILE if test(st.st_mode)), None)


def check_target(flag: str, value, st: os.stat_result | None) -> None:
    """Refuse an output target that is not a regular file or a new name."""
    what = not_a_file(st)
    if what is None:
        return
    if what == "an existing directory":
        raise InputError(
            f"{flag} {_shown(value)} is an existing directory; give a file name, e.g. "
            f"{_shown(os.path.join(str(value), Path(str(value)).name + '.out'))}"
        )
    raise InputError(
        f"{flag} {_shown(value)} is {what}, not a regular file; outputs are written only to regular "
        f"files or new names, choose another {flag}"
    )


class _Inputs:
    """The files a command reads: real paths, folders, and (on demand) the identities of every file."""

    def __init__(self, inputs) -> None:
        self.shown: list[tuple[str, Path, bool]] = []  # (as given, real path, is a folder)
        for given in inputs:
            if not given or not os.path.exists(os.path.expanduser(str(given))):
                continue
            real = _real(given)
            self.shown.append((str(given), real, real.is_dir()))
        self._ids: dict[tuple[int, int], str] | None = None

    def identities(self) -> dict[tuple[int, int], str]:
        """(st_dev, st_ino) → the input it belongs to, for every input file (input folders walked)."""
        if self._ids is None:
            self._ids = {}
            for shown, real, is_dir in self.shown:
                paths = [real]
                if is_dir:
                    paths = [Path(root) / f for root, _, files in os.walk(real) for f in files]
                for path in paths:
                    try:
                        st = os.stat(path)
                    except OSError:
                        continue
                    inside = os.path.join(shown, os.path.relpath(path, real)) if is_dir else shown
                    self._ids.setdefault((st.st_dev, st.st_ino), inside)
        return self._ids


@dataclass
class PlannedOutput:
    flag: str  # the option that named it, for messages ("--out")
    path: Path  # where the finished file goes
    partial: Path  # where it is written meanwhile
    created: bool = False  # the temporary file exists because this plan made it
    committed: bool = False


class OutputPlan:
    """The outputs of one command, checked up front; `commit()` renames them into place, `discard()` cleans."""

    def __init__(
        self, outputs: dict[str, str | os.PathLike | None], inputs: list[str | os.PathLike] = ()
    ) -> None:
        """`outputs`: option name → path (empty or None: not written); `inputs`: files/folders read."""
        self.outputs: dict[str, PlannedOutput] = {}
        self._created_dirs: list[Path] = []
        read = _Inputs(inputs)
        seen: dict[Path, str] = {}
        seen_ids: dict[tuple[int, int], str] = {}
        for flag, value in outputs.items():
            if not value:
                continue
            path = Path(os.path.expanduser(str(value)))
            real = _real(path)
            st = _stat(real, flag, value)
            for shown, inp, is_dir in read.shown:
                if real == inp:
                    raise InputError(
                        f"{flag} {_shown(value)} would overwrite the input {_shown(shown)}; choose another {flag}"
                    )
                if is_dir and _is_within(real, inp):
                    raise InputError(
                        f"{flag} {_shown(value)} is inside the input folder {_shown(shown)}; outputs are "
                        f"never written into an input, choose a {flag} outside it"
                    )
            if st is not None and stat.S_ISREG(st.st_mode):
                same = read.identities().get((st.st_dev, st.st_ino))
                if same is not None:
                    raise InputError(
                        f"{flag} {_shown(value)} is the same file as the input {_shown(same)} (a hard link); "
                        f"replacing it would replace the input, choose another {flag}"
                    )
            if real in seen or (st is not None and (st.st_dev, st.st_ino) in seen_ids):
                other = seen.get(real) or seen_ids[(st.st_dev, st.st_ino)]
                raise InputError(
                    f"{other} and {flag} name the same file {_shown(value)}; give each its own path"
                )
            check_target(flag, value, st)
            seen[real] = flag
            if st is not None:
                seen_ids[(st.st_dev, st.st_ino)] = flag
            self.outputs[flag] = PlannedOutput(flag, path, partial_name(path))

    def prepare(self) -> OutputPlan:
        """Clean stale partials, create missing folders and every temporary file (fails fast, exit 2)."""
        try:
            for out in self.outputs.values():
                self._make_parent(out)
                remove_stale_partials(out.path.parent)
                try:
                    out.partial.unlink(missing_ok=True)  # our own pid's name: a leftover of this process
                    with open(out.partial, "xb"):
                        out.created = True
                except OSError as err:
                    raise InputError(
                        f"{out.flag} {_shown(out.path)} cannot be written ({err.strerror or err}); "
                        f"choose a writable {out.flag}"
                    ) from None
        except BaseException:
            self.discard()
            raise
        return self

    def _make_parent(self, out: PlannedOutput) -> None:
        parent = out.path.parent if str(out.path.parent) else Path(".")
        missing: list[Path] = []
        probe = parent
        while (st := _stat(probe, out.flag, out.path)) is None:
            missing.append(probe)
            if probe.parent == probe:
                break
            probe = probe.parent
        if st is not None and not stat.S_ISDIR(st.st_mode):
            raise InputError(
                f"{out.flag} {_shown(out.path)}: {_shown(probe)} is a file, not a folder; "
                f"choose another {out.flag}"
            )
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except OSError as err:
                raise InputError(
                    f"{out.flag} {_shown(out.path)}: cannot create folder {_shown(folder)} "
                    f"({err.strerror or err}); choose another {out.flag}"
                ) from None
            self._created_dirs.append(folder)

    def partial(self, flag: str) -> Path | None:
        """Where the output named by `flag` is written until `commit()` (None when it is not written)."""
        out = self.outputs.get(flag)
        return out.partial if out else None

    def path(self, flag: str) -> Path | None:
        out = self.outputs.get(flag)
        return out.path if out else None

    def commit(self, final: bool = True) -> None:
        """Rename every finished temporary file into place, all inside one `interrupts.committing()` (an
        output left empty by its writer is an error; the data reach the disk before the renames)."""
        outs = list(self.outputs.values())
        for out in outs:
            if not out.partial.exists() or out.partial.stat().st_size == 0:
                raise InputError(f"{out.flag} {_shown(out.path)}: nothing was written; no output replaced")
            check_target(out.flag, out.path, _stat(out.path, out.flag, out.path))  # not swapped meanwhile
            fsync_file(out.partial)
        interrupts.pause_point("before-commit")
        with interrupts.committing(final):
            for k, out in enumerate(outs):
                os.replace(out.partial, out.path)
                out.committed = True
                if k == 0:
                    interrupts.pause_point("commit")
            for folder in dict.fromkeys(out.path.parent for out in outs):
                fsync_dir(folder if str(folder) else ".")
        interrupts.pause_point("after-commit")
        self._created_dirs.clear()

    def discard(self) -> None:
        """Remove every temporary file not yet committed, and the folders this plan created (if empty)."""
        for out in self.outputs.values():
            if out.created and not out.committed:
                try:
                    out.partial.unlink(missing_ok=True)
                except OSError:
                    pass
        for folder in reversed(self._created_dirs):
            try:
                folder.rmdir()
            except OSError:
                pass
        self._created_dirs.clear()

    def __enter__(self) -> OutputPlan:
        return self.prepare()

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self.commit()
        finally:
            self.discard()


def _shown(value) -> str:
    """A path or name as echoed in a message: control characters escaped, long text shortened."""
    return printable(str(value), 120)


def printable(text: str, limit: int = 300) -> str:
    """`text` with control characters escaped and at most `limit` characters (what an error line echoes)."""
    out = "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in text)
    if len(out) <= limit:
        return out
    keep = max(0, limit - 20)
    return out[:keep] + f"… (+{len(out) - keep} chars)"
