"""The interactive session of `query --interactive` and `run --interactive`: options, checks, wiring.

The scene and the encoder are loaded once; `cli.prompt` reads the questions, `cli.session` answers them,
and `recorders.rerun.live` streams each answer to a viewer spawned here (`--spawn`), a viewer or proxy
already running (`--connect rerun+http://HOST:PORT/proxy`) and/or a file (`--out`, written under a
temporary name and renamed when the session ends with Ctrl-D or `:quit`).
"""

from __future__ import annotations

import argparse
import contextlib
import re
import socket
import sys

from search3d_rec.errors import InputError

DEFAULT_VIEWER_PORT = 9876
VIEWER_URL = re.compile(r"^rerun(\+https?)?://[A-Za-z0-9.\-\[\]:]+(:\d{1,5})?/proxy$")


def add_live_options(p: argparse.ArgumentParser, *, spawn: bool = True) -> None:
    """--interactive and where its answers go. `spawn`: also add --spawn / --connect / --port (`run` has
    its own --spawn and --port and gets only --connect)."""
    p.add_argument(
        "--interactive",
        action="store_true",
        help="keep the scene and encoder loaded and answer questions at a prompt (:help lists its commands)",
    )
    if spawn:
        view = p.add_mutually_exclusive_group()
        view.add_argument("--spawn", action="store_true", help="open the Rerun viewer and stream to it")
        view.add_argument("--connect", metavar="URL", default="", help=CONNECT_HELP)
        p.add_argument("--port", type=int, default=DEFAULT_VIEWER_PORT, help="port of the viewer --spawn opens")


CONNECT_HELP = "stream to the viewer or proxy at URL (rerun+http://HOST:PORT/proxy)"


def check_port(port: int, flag: str) -> None:
    if not 1 <= port <= 65535:
        raise InputError(f"{flag} must be between 1 and 65535, got {port}")


def check_viewer_url(url: str) -> None:
    if not VIEWER_URL.match(url):
        raise InputError(
            f"--connect {url!r} is not a viewer address; use rerun+http://HOST:PORT/proxy "
            "(e.g. rerun+http://127.0.0.1:9876/proxy, what `rerun` prints when it starts)"
        )


def check_viewer_reachable(url: str, timeout: float = 3.0) -> None:
    """InputError unless something listens at the viewer address (checked before the scene is loaded)."""
    from urllib.parse import urlsplit

    parts = urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "http://", 1))
    host, port = parts.hostname or "127.0.0.1", parts.port or 9876
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as err:
        raise InputError(
            f"no viewer at {url} ({err.strerror or err}); start one with `rerun` (it listens on "
            "rerun+http://127.0.0.1:9876/proxy) or use --spawn"
        ) from None


def check_live_options(args: argparse.Namespace) -> None:
    """The session's options, before anything is loaded."""
    if (args.spawn or args.connect) and not args.interactive:
        raise InputError("--spawn and --connect stream a session's answers: add --interactive")
    if args.spawn:
        check_port(args.port, "--port")
    if args.connect:
        check_viewer_url(args.connect)
        check_viewer_reachable(args.connect)


def interactive_session(
    args: argparse.Namespace, config, scene, encoder, *, plan=None, queries: list[str] = (),
    gravity=None, name: str = "", recording_id: str | None = None, first_index: int = 0,
) -> int:
    """Answer `queries`, then the prompt's questions, on a loaded scene (anything with `.mesh` and
    `.hierarchy`); returns the exit code.

    `plan`: the command's OutputPlan when the session writes `--out` (committed when the session ends);
    `run --interactive` passes none (its files are complete before the prompt opens), its gravity, its
    recording id and the number of queries it answered, so the answers continue its recording's `query`
    timeline in the same viewer."""
    from search3d_rec.cli.checks import MAX_QUERY_CHARS
    from search3d_rec.cli.prompt import interact
    from search3d_rec.cli.session import QuerySession, Settings

    out = plan.partial("--out") if plan is not None and args.out else None
    connect = args.connect or (f"rerun+http://127.0.0.1:{args.port}/proxy" if plan is None and args.spawn else None)
    spawn = args.spawn and plan is not None  # `run --spawn` opened the viewer already
    recorder = None
    with plan if plan is not None else contextlib.nullcontext():
        if out or spawn or connect:
            from recorders.rerun.live import LiveQueryRecorder

            recorder = LiveQueryRecorder(
                args.out if out else None, spawn=spawn, port=args.port, connect=connect, partial=out,
                recording_id=recording_id,
            )
        elif sys.stdin.isatty():
            print("no viewer: answers are printed only (add --spawn, --connect URL or --out FILE)", file=sys.stderr)
        with recorder or contextlib.nullcontext():  # the recording closes on success, aborts on failure
            if recorder is not None:
                recorder.show_scene(scene.mesh, scene.hierarchy, name=name, gravity=gravity)
            settings = Settings(config.level, config.search_mode, config.top)
            session = QuerySession(
                scene, encoder, settings, recorder=recorder, first_index=first_index, max_chars=MAX_QUERY_CHARS
            )
            return interact(session, as_json=args.json, first=list(queries))
