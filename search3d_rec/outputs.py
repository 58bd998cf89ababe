"""Output safety for every command: outputs are resolved and checked before any work, written under a
temporary name beside the target and renamed into place only when the whole command has succeeded.

`OutputPlan` refuses (InputError, exit 2) an output that is one of the inputs (or a file inside an input
folder), names the same file as another output, is an existing directory, or cannot be created: the
temporary `.<name>.<pid>.partial` file is created in the target folder up front, so an unwritable or
impossible path fails in milliseconds, not after the pipeline. An existing output is never touched before
its replacement is complete; on failure or interruption every temporary file (and any folder the plan
created) is removed. Partial files of processes that are no longer running (a SIGKILL, a power cut) are
removed the next time a command writes into that folder, with one warning saying so.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

_PARTIAL = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.(partial|tmp)$")


def partial_name(path: str | os.PathLike, pid: int | None = None) -> Path:
    """The temporary name of an output while it is being written: `.<name>.<pid>.partial` beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid() if pid is None else pid}.partial")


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
    """Remove `.<name>.<pid>.partial|tmp` files in `folder` whose process is gone; returns what was removed."""
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = _PARTIAL.match(entry.name)
        if not match or int(match["pid"]) == os.getpid() or pid_alive(int(match["pid"])):
            continue
        try:
            if entry.is_file() and not entry.is_symlink():
                entry.unlink()
                removed.append(entry)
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
        real_inputs = [(str(i), _real(i)) for i in inputs if i and os.path.exists(os.path.expanduser(str(i)))]
        seen: dict[Path, str] = {}
        for flag, value in outputs.items():
            if not value:
                continue
            path = Path(os.path.expanduser(str(value)))
            real = _real(path)
            for shown, inp in real_inputs:
                inside = inp.is_dir() and _is_within(real, inp) and real.exists()
                if real == inp or inside:
                    raise InputError(
                        f"{flag} {_shown(value)} would overwrite the input {_shown(shown)}; choose another {flag}"
                    )
            if real in seen:
                raise InputError(
                    f"{seen[real]} and {flag} name the same file {_shown(value)}; give each its own path"
                )
            if real.is_dir():
                raise InputError(
                    f"{flag} {_shown(value)} is an existing directory; give a file name, e.g. "
                    f"{_shown(os.path.join(str(value), Path(str(value)).name + '.out'))}"
                )
            seen[real] = flag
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
        while not probe.exists():
            missing.append(probe)
            if probe.parent == probe:
                break
            probe = probe.parent
        if probe.exists() and not probe.is_dir():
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

    def commit(self) -> None:
        """Rename every finished temporary file into place (an output left empty by its writer is an error)."""
        for out in self.outputs.values():
            if not out.partial.exists() or out.partial.stat().st_size == 0:
                raise InputError(f"{out.flag} {_shown(out.path)}: nothing was written; no output replaced")
        for out in self.outputs.values():
            os.replace(out.partial, out.path)
            out.committed = True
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
        if exc_type is None:
            self.commit()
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
