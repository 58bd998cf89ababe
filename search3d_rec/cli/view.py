"""`search3d-rec view RECORDING.rrd --frame N`: open a recording in the Rerun viewer with the time cursor on
input frame N (what `search` prints for a hit whose recording was written with `batch --record`).

Rerun 0.41 sets a time cursor from the command line only for server URLs (`#when=`); for a file the viewer
is driven through its client API: start a viewer (listening on 127.0.0.1 only) or reuse one already
listening on `--port`, open the file, set the `frame` timeline. The recording is read first: a file that
is no recording, one without a `frame` timeline, or a frame outside the recording's frames is refused
before any viewer starts, and a viewer this command started is stopped again when anything after its
start fails (the viewer's own log lines never reach the terminal).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

from search3d_rec.errors import InputError
from search3d_rec.outputs import printable

VIEWER_START_S = 30.0  # a viewer that does not listen by then is reported as failed


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("view", help="open a recording in the viewer at an input frame")
    p.add_argument("recording", help="an .rrd written by `run` or `batch --record`")
    p.add_argument("--frame", type=int, required=True, help="input frame index to put the time cursor on")
    p.add_argument("--port", type=int, default=9876, help="viewer port on 127.0.0.1")
    p.add_argument("--headless", action="store_true", help="no window (for scripts and tests)")


def frame_range(path: str) -> tuple[int, int]:
    """(first, last) input frame on the recording's `frame` timeline; InputError for a file Rerun cannot
    read or a recording without frames."""
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    try:
        reader = RrdReader(path)
        try:
            chunks = reader.store().stream()  # uses the footer's manifest
        except RuntimeError:  # a file without footer (its writer was killed) is still readable in order
            chunks = reader.stream()
        lo = hi = None
        for chunk in chunks:
            if "frame" not in chunk.timeline_names:
                continue
            values = pc.min_max(chunk.to_record_batch().column("frame"))
            first, last = values["min"].as_py(), values["max"].as_py()
            if first is not None:
                lo = first if lo is None else min(lo, first)
                hi = last if hi is None else max(hi, last)
    except RuntimeError as err:
        said = " ".join(str(err).split()).split(": ", 1)[-1]
        raise InputError(
            f"{printable(path, 120)} is not a readable Rerun recording ({printable(said, 100)}); "
            "pass an .rrd written by `run` or `batch --record`"
        ) from None
    if lo is None:
        raise InputError(
            f"{printable(path, 120)} has no `frame` timeline (no camera frames were recorded); "
            "open it with `rerun` instead"
        )
    return int(lo), int(hi)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _viewer_executable() -> str:
    beside = os.path.join(os.path.dirname(sys.executable), "rerun")  # the viewer of this rerun-sdk
    found = beside if os.path.isfile(beside) else shutil.which("rerun")
    if not found:
        raise InputError("the Rerun viewer (`rerun`) is not installed; pip install rerun-sdk")
    return found


def start_viewer(port: int, headless: bool) -> tuple[subprocess.Popen, object]:
    """A new viewer bound to 127.0.0.1:`port`, its output going to a temporary log; (process, log)."""
    argv = [_viewer_executable(), "--bind", "127.0.0.1", "--port", str(port), "--hide-welcome-screen"]
    argv += ["--expect-data-soon"] + (["--headless"] if headless else [])
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen(
        argv, stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True
    )
    deadline = time.monotonic() + VIEWER_START_S
    while not _listening(port):
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_viewer(proc)
            raise InputError(f"the Rerun viewer did not start on 127.0.0.1:{port} ({_last_line(log)})")
        time.sleep(0.05)
    return proc, log


def _last_line(log) -> str:
    log.seek(0)
    lines = [ln.strip() for ln in log.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    text = re.sub(r"\x1b\[[0-9;]*m", "", lines[-1]) if lines else "no output"
    return printable(text, 120)


def stop_viewer(proc: subprocess.Popen) -> None:
    """End a viewer this command started: its whole process group (the `rerun` launcher and the viewer
    binary it starts), SIGTERM then SIGKILL."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # the viewer binary ends after its launcher
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.05)


def open_at_frame(path: str, frame: int, *, port: int = 9876, headless: bool = False):
    """A viewer client showing `path` with the `frame` timeline at `frame`, and the viewer process this
    call started (None when a viewer was already listening on `port`). On failure the started viewer is
    stopped before the error propagates."""
    from rerun.experimental import ViewerClient

    proc = log = None
    if not _listening(port):
        proc, log = start_viewer(port, headless)
    try:
        client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
        client.open(os.path.abspath(path))
        client.set_time("frame", sequence=int(frame), play_state="paused")
    except BaseException as err:
        if proc is not None:
            stop_viewer(proc)
        if isinstance(err, Exception):
            said = printable(" ".join(str(err).split()), 120)
            raise InputError(f"the viewer could not open {printable(path, 120)} ({said})") from None
        raise
    finally:
        if log is not None:
            log.close()
    return client, proc


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.port <= 65535:
        raise InputError(f"--port must be between 1 and 65535, got {args.port}")
    if not os.path.isfile(args.recording):
        raise InputError(f"{args.recording}: no such recording; write one with `search3d-rec batch --record`")
    if args.frame < 0:
        raise InputError("--frame must be >= 0")
    first, last = frame_range(args.recording)
    if not first <= args.frame <= last:
        raise InputError(
            f"--frame {args.frame} is outside the recording's frames {first}..{last}; pick one in that range"
        )
    _, proc = open_at_frame(args.recording, args.frame, port=args.port, headless=args.headless)
    owner = f" (viewer process {proc.pid})" if proc is not None else ""
    print(f"viewer on 127.0.0.1:{args.port}{owner}: {args.recording} at frame {args.frame}")
    return 0
