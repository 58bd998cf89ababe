"""`search3d-rec view RECORDING.rrd --frame N`: open a recording in the Rerun viewer with the time cursor on
input frame N (what `search` prints for a hit whose recording was written with `batch --record`).

Rerun 0.41 sets a time cursor from the command line only for server URLs (`#when=`); for a file the viewer
is driven through its client API: spawn (or reuse) a viewer, open the file, set the `frame` timeline.
"""

from __future__ import annotations

import argparse
import os
import sys

from search3d_rec.errors import InputError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("view", help="open a recording in the viewer at an input frame")
    p.add_argument("recording", help="an .rrd written by `run` or `batch --record`")
    p.add_argument("--frame", type=int, required=True, help="input frame index to put the time cursor on")
    p.add_argument("--port", type=int, default=9876, help="viewer port on 127.0.0.1")
    p.add_argument("--headless", action="store_true", help="no window (for scripts and tests)")


def open_at_frame(path: str, frame: int, *, port: int = 9876, headless: bool = False, detach: bool = True):
    """A viewer client showing `path` with the `frame` timeline at `frame` (the caller may close it)."""
    from rerun.experimental import ViewerClient

    beside = os.path.join(
        os.path.dirname(sys.executable), "rerun"
    )  # the viewer of this environment's rerun-sdk
    client = ViewerClient.spawn(
        headless=headless,
        port=port,
        hide_welcome_screen=True,
        detach_process=detach,
        executable_path=beside if os.path.isfile(beside) else None,
    )
    client.open(os.path.abspath(path))
    client.set_time("frame", sequence=int(frame), play_state="paused")
    return client


def run(args: argparse.Namespace) -> int:
    if not os.path.isfile(args.recording):
        raise InputError(f"{args.recording}: no such recording; write one with `search3d-rec batch --record`")
    if args.frame < 0:
        raise InputError("--frame must be >= 0")
    open_at_frame(args.recording, args.frame, port=args.port, headless=args.headless)
    print(f"viewer on 127.0.0.1:{args.port}: {args.recording} at frame {args.frame}")
    return 0
