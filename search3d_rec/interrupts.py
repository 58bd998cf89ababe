"""Ctrl-C and SIGTERM: what a command does when stopped, and the commit that a signal cannot split.

Until a command commits its outputs, SIGINT raises `KeyboardInterrupt` and SIGTERM raises `Terminated` in
the main thread, so the same clean-up runs (exit 130 / 143, nothing replaced). The commit — renaming every
finished temporary file into place — runs inside `committing()`: both signals are blocked in the calling
thread (`pthread_sigmask`) and the handlers are switched to ones that only note the signal, before the
first rename. Python runs signal handlers in the main thread whichever thread the kernel delivered the
signal to, so it is the handler switch that makes the commit whole; the mask keeps the renames' system
calls from being interrupted. After a final commit the command is *finishing*: a signal is noted, never
raised (also not inside a library's finaliser), and the command ends with its own exit code and one line
saying that it finished (`late_signal()`).

Pause points (tests only): with `SEARCH3D_REC_PAUSE_AT=<point>` and `SEARCH3D_REC_PAUSE_DIR=<dir>` in the
environment, the process writes `<dir>/<point>.reached` (its pid) when it reaches `pause_point(<point>)`
and waits until `<dir>/<point>.go` exists. A test sends its signal while the process waits there, then
writes the signal's number into the go file; the process does not go on until that signal was handled, so
the outcome never depends on how busy the machine is. Points: `pipeline` (after the geometry step),
`before-commit`, `commit` (between the renames of a command's first and second output), `after-commit`,
`batch-recording` (a batch recording starts), `index-locked` (an index update holds its lock).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

PAUSE_AT = "SEARCH3D_REC_PAUSE_AT"
PAUSE_DIR = "SEARCH3D_REC_PAUSE_DIR"
PAUSE_LIMIT_S = 600.0  # a test that never releases its pause point must not hang forever
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_noted: list[int] = []  # signals that arrived while they were only noted
_handled_count: dict[int, int] = {}  # signal → how often a handler of this module ran for it
_expected: list[tuple[int, int]] = []  # (signal a test sent at a pause point, its count before the pause)
_state = {"finishing": False}


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that the same clean-up runs."""


def _raise(signum: int, frame) -> None:
    _handled(signum)
    if signum == signal.SIGTERM:
        raise Terminated()
    raise KeyboardInterrupt()


def _note(signum: int, frame) -> None:
    _noted.append(signum)
    _handled(signum)


def _handled(signum: int) -> None:
    _handled_count[signum] = _handled_count.get(signum, 0) + 1


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def name(signum: int) -> str:
    return signal.Signals(signum).name


def install() -> dict:
    """SIGINT and SIGTERM raise from now on (see the module doc); returns the previous handlers for
    `restore`. Outside the main thread nothing is changed (signals are the main thread's business)."""
    if not _main_thread():
        return {}
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    _noted.clear()
    _expected.clear()
    _state["finishing"] = False
    for s in STOP_SIGNALS:
        signal.signal(s, _raise)
    return previous


def restore(previous: dict) -> None:
    """Put back the handlers `install` replaced."""
    for s, handler in previous.items():
        signal.signal(s, handler if handler is not None else signal.SIG_DFL)


def note_only() -> None:
    """From now on SIGINT / SIGTERM are noted, not raised (the process is finishing or exiting)."""
    if _main_thread():
        for s in STOP_SIGNALS:
            signal.signal(s, _note)


@contextlib.contextmanager
def committing(final: bool = True) -> Iterator[None]:
    """The renames of a commit: signals blocked and only noted meanwhile.

    `final`: the command has nothing left that a signal should stop; it stays finishing (signals noted)
    to its end. Otherwise (one recording of a batch) the raising handlers come back after the renames, and
    a signal that arrived during them is raised then, when the committed outputs are whole."""
    if not _main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    seen = len(_noted)
    try:
        note_only()
        if final:
            _state["finishing"] = True
        yield
    finally:
        if not final:
            restore(previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    _settle()
    if not final and len(_noted) > seen:
        arrived = _noted[seen:]
        del _noted[seen:]
        if signal.SIGTERM in arrived:
            raise Terminated()
        raise KeyboardInterrupt()


def finishing() -> bool:
    """True once a final commit has begun."""
    return _state["finishing"]


def late_signal() -> int | None:
    """The first stop signal that arrived after the final commit began (None: none)."""
    return _noted[0] if _noted and _state["finishing"] else None


def take_noted() -> list[int]:
    """The noted signals, forgotten (a command that waits for Ctrl-C after finishing consumes them)."""
    out = list(_noted)
    _noted.clear()
    return out


def wait_for_stop(poll_s: float = 0.2) -> int:
    """Block until SIGINT or SIGTERM arrives (in the finishing state, where they are only noted)."""
    while not _noted:
        time.sleep(poll_s)
    return take_noted()[0]


# ---------------------------------------------------------------------------------------------- tests


def pause_point(point: str) -> None:
    """The test hook described in the module doc; nothing happens unless the environment names `point`."""
    if os.environ.get(PAUSE_AT) != point or not os.environ.get(PAUSE_DIR):
        return
    folder = Path(os.environ[PAUSE_DIR])
    before = dict(_handled_count)
    tmp = folder / f".{point}.{os.getpid()}.reached"
    tmp.write_text(str(os.getpid()))
    os.replace(tmp, folder / f"{point}.reached")
    go = folder / f"{point}.go"
    deadline = time.monotonic() + PAUSE_LIMIT_S
    while not go.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"pause point {point}: {go} was not created within {PAUSE_LIMIT_S:.0f} s")
        time.sleep(0.01)
    text = go.read_text().strip()
    if text:
        _expected.append((int(text), before.get(int(text), 0)))
        if signal.pthread_sigmask(signal.SIG_BLOCK, []) & set(STOP_SIGNALS) != set():
            return  # blocked here: handled once `committing` unblocks (`_settle`)
        _settle()


def _settle() -> None:
    """Wait until the signal a test sent at a pause point has been handled (raised or noted)."""
    deadline = time.monotonic() + PAUSE_LIMIT_S
    while _expected and time.monotonic() < deadline:
        if all(_handled_count.get(sig, 0) > base for sig, base in _expected):
            _expected.clear()
            return
        time.sleep(0.001)
    _expected.clear()
