"""`search3d-rec app scene.s3d`: a local web page to ask a scene questions, with Rerun's web viewer in it.

The scene and the encoder are loaded once; the page (`cli.webapp.server`, FastAPI served by uvicorn) sends
each question to one `QuerySession`, shows the ranked hits with their best-view crops, and every answer is
streamed on the `query` timeline into the rerun-sdk's own web viewer (`rerun --serve-web`, started here),
embedded in the page. Everything binds 127.0.0.1 unless `--host` says otherwise (with a warning).
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os
import socket
import sys

from search3d_rec.cli.common import DEVICES, LEVELS, MODES, config_option, pipeline_config
from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

DEFAULT_PORT = 8765
DEFAULT_VIEWER_PORT = 9877  # the viewer's gRPC stream (9876 is left to a native viewer)
DEFAULT_WEB_VIEWER_PORT = 9090


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("app", help="a local web page to ask a scene questions, the viewer embedded")
    p.add_argument("scene", help="a .s3d scene file written by `run`")
    p.add_argument("--recording", default="", help="the run's .rrd: the hits' best-view crops come from its frames")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="port of the page")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the page and the viewer's stream bind (default loopback only; another address exposes "
        "the scene to whoever can reach it)",
    )
    p.add_argument("--viewer-port", type=int, default=DEFAULT_VIEWER_PORT, help="port of the viewer's stream (gRPC)")
    p.add_argument(
        "--web-viewer-port", type=int, default=DEFAULT_WEB_VIEWER_PORT, help="port of the web viewer's own files"
    )
    p.add_argument("--no-viewer", action="store_true", help="the page without the embedded viewer")
    p.add_argument("--encoder", default=None, help="encoder spec (default: the one the scene was built with)")
    config_option(p, "--device", "device", "where the encoder runs", choices=DEVICES)
    config_option(p, "--level", "level", "the page's default query level", choices=LEVELS)
    config_option(p, "--mode", "search_mode", "the page's default segment score", choices=MODES)
    config_option(p, "--top", "top", "the page's default results per query", type=int)
    p.add_argument("--rate", type=float, default=4.0, help="questions per second per client after a burst of 12")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bindable(host: str, port: int, flag: str) -> None:
    """InputError unless `host:port` can be bound now (the port is free and the address is this machine's)."""
    if not 1 <= port <= 65535:
        raise InputError(f"{flag} must be between 1 and 65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror:
        raise InputError(f"--host {host!r} is not an address of this machine; use e.g. 127.0.0.1") from None
    family, _, _, _, address = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as err:
            raise InputError(f"{flag} {port} on {host} cannot be used ({err.strerror}); pick another {flag}") from None


def check_options(args: argparse.Namespace, config) -> None:
    from search3d_rec.cli.checks import check_top
    from search3d_rec.cli.session import MAX_TOP

    check_top(config.top)
    if config.top > MAX_TOP:
        raise InputError(f"--top must be at most {MAX_TOP} on the page, got {config.top}")
    if not args.rate > 0:
        raise InputError(f"--rate must be a positive number of questions per second, got {args.rate}")
    ports = {"--port": args.port}
    if not args.no_viewer:
        ports.update({"--viewer-port": args.viewer_port, "--web-viewer-port": args.web_viewer_port})
    if len(set(ports.values())) < len(ports):
        raise InputError(f"{', '.join(ports)} must be different ports, got {', '.join(map(str, ports.values()))}")
    for flag, port in ports.items():
        check_bindable(args.host, port, flag)
    if args.recording and not os.path.isfile(args.recording):
        raise InputError(f"--recording {args.recording} not found; pass the .rrd `run --out` wrote for this scene")


def run(args: argparse.Namespace) -> int:
    from search3d_rec.cli.session import QuerySession, Settings
    from search3d_rec.cli.webapp.crops import BestViewCrops, RecordingSource, input_source
    from search3d_rec.encoders import get_encoder
    from search3d_rec.scenefile import check_encoder, load_scene

    config = pipeline_config(args, encoder="auto")
    check_options(args, config)
    if not os.path.exists(args.scene):
        raise InputError(
            f"scene file {args.scene} not found; write one with `search3d-rec run INPUT --scene-out {args.scene}`"
        )
    if not is_loopback(args.host):
        print(  # printed, not logged: --quiet holds warnings back until a command ends, and this one serves
            f"search3d-rec: warning: --host {args.host}: the page and the viewer's stream are open to every "
            "machine that can reach this one; anyone there can ask questions and see the scene (there is no login)",
            file=sys.stderr,
            flush=True,
        )
    scene = load_scene(args.scene)
    encoder = get_encoder(args.encoder or scene.encoder_name, device=config.device)
    check_encoder(scene, encoder)
    source = RecordingSource(args.recording) if args.recording else input_source(scene.provenance)
    crops = BestViewCrops(scene, source)
    title = str(scene.provenance.get("scan") or os.path.basename(args.scene))

    viewer = recorder = None
    try:
        if not args.no_viewer:
            from recorders.rerun.live import LiveQueryRecorder, WebViewerServer

            viewer = WebViewerServer(
                host=args.host, grpc_port=args.viewer_port, web_port=args.web_viewer_port,
                allow_origin=f"http://*:{args.port}",
            )
            recorder = LiveQueryRecorder(None, connect=viewer.grpc_url)
            recorder.show_scene(scene.mesh, scene.hierarchy, name=title)
        session = QuerySession(
            scene, encoder, Settings(config.level, config.search_mode, config.top), recorder=recorder
        )
        serve(args, session, crops, viewer, title)
    finally:
        if recorder is not None:
            try:
                recorder.close()
            except RuntimeError as err:  # the viewer's stream ended before the page (its process was stopped)
                log.warning("the viewer's stream ended early: %s", str(err)[:200])
        if viewer is not None:
            viewer.stop()
    return 0


def serve(args: argparse.Namespace, session, crops, viewer, title: str) -> None:
    """Run the page until Ctrl-C."""
    import uvicorn

    from search3d_rec.cli.webapp.limits import RateLimiter
    from search3d_rec.cli.webapp.server import ViewerLink, create_app
    from search3d_rec.interrupts import Terminated

    link = ViewerLink(viewer.web_url, viewer.grpc_port) if viewer is not None else None
    hosts = [] if is_loopback(args.host) else ["*"] if args.host in ("0.0.0.0", "::") else [args.host]
    app = create_app(session, crops=crops, viewer=link, limiter=RateLimiter(rate=args.rate), hosts=hosts,
                     title=title)
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    shown = f"[{shown}]" if ":" in shown else shown
    print(f"search3d-rec app: open http://{shown}:{args.port}/ (Ctrl-C stops)", file=sys.stderr, flush=True)
    server = uvicorn.Server(
        uvicorn.Config(app, host=args.host, port=args.port, log_level="warning", access_log=False,
                       server_header=False)
    )
    try:
        server.run()
    except Terminated:
        raise
    except KeyboardInterrupt:  # uvicorn re-raises the Ctrl-C it stopped on: the normal end
        pass
