"""`search3d-rec run`: build the hierarchy of a recording, record every step to Rerun, answer queries."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
import uuid

from search3d_rec.cli.common import (
    LEVELS,
    MODES,
    add_input_arguments,
    add_method_options,
    config_option,
    dumps,
    loader_options,
    open_input,
    pipeline_config,
    print_results,
    result_json,
)
from search3d_rec.cli.live import CONNECT_HELP, add_live_options, check_viewer_reachable, check_viewer_url
from search3d_rec.errors import InputError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("run", help="build the hierarchy, record every step to Rerun, answer queries")
    add_input_arguments(p)
    p.add_argument("--query", action="append", default=[], help="a text query (repeatable)")
    p.add_argument("--out", default="run.rrd", help="Rerun recording to write ('' for none)")
    p.add_argument("--scene-out", default="scene.s3d", help="scene file to write ('' for none)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--spawn", action="store_true", help="open the Rerun viewer")
    view.add_argument("--serve", action="store_true", help="serve the recording on 127.0.0.1 for a viewer")
    view.add_argument("--connect", metavar="URL", default="", help=CONNECT_HELP)
    p.add_argument("--port", type=int, default=9876, help="port for --serve and --spawn")
    add_live_options(p, spawn=False)
    add_method_options(p)
    p.add_argument(
        "--geometry",
        choices=["given", "fused"],
        default="given",
        help="given: the input's own mesh when it has one, else TSDF fusion of its frames; fused: always fuse "
        "(the input's mesh and its per-vertex ground truth are set aside)",
    )
    config_option(p, "--level", "level", "query level", choices=LEVELS)
    config_option(
        p,
        "--mode",
        "search_mode",
        "segment score: mean (paper) or max of the object and segment cosines, or the segment's alone",
        choices=MODES,
    )
    config_option(p, "--top", "top", "results per query", type=int)
    p.add_argument("--json", action="store_true", help='print {"summary": ..., "queries": [...]} as JSON')


def run(args: argparse.Namespace) -> int:
    from search3d_rec import interrupts
    from search3d_rec.cli.checks import check_against_input, check_loader_options, check_run_options
    from search3d_rec.cli.console import flush_stdout
    from search3d_rec.outputs import OutputPlan
    from search3d_rec.pipeline import prepare_encoder, run_pipeline
    from search3d_rec.progress import Progress
    from search3d_rec.recorder import NullRecorder

    # parse → validate options and outputs → open inputs → run; the outputs are committed together at the end
    config = pipeline_config(args)
    extra_inputs = check_run_options(args, config)
    if args.connect:
        check_viewer_url(args.connect)
        check_viewer_reachable(args.connect)
    if args.interactive and args.serve:
        raise InputError("--serve ends with the pipeline; with --interactive use --spawn or --connect URL")
    plan = OutputPlan({"--out": args.out, "--scene-out": args.scene_out}, inputs=[args.input, *extra_inputs])
    check_loader_options(args.input, args.loader, loader_options(args))
    started = time.perf_counter()
    recording_id = str(uuid.uuid4()) if args.interactive else None  # the session continues this recording
    encoder = prepare_encoder(config, args.query)  # fail fast on an unusable encoder or query
    recorder = None
    with plan:
        scan = open_input(args)
        if args.geometry == "fused":
            scan = scan.with_mesh(None)
            scan.gt = None  # per-vertex labels of the set-aside mesh
        check_against_input(config, scan)
        if args.out or args.spawn or args.serve or args.connect:
            from recorders.rerun import RerunRecorder

            recorder = RerunRecorder(
                args.out or None,
                serve=args.serve,
                spawn=args.spawn,
                port=args.port,
                partial=plan.partial("--out"),
                connect=args.connect or None,
                recording_id=recording_id,
            )
        with recorder or contextlib.nullcontext():  # the recorder closes on success, aborts on failure
            with Progress(enabled=not args.quiet) as progress:
                result = run_pipeline(
                    scan,
                    config,
                    recorder=recorder or NullRecorder(),
                    progress=progress,
                    queries=args.query,
                    encoder=encoder,
                    scene_out=plan.partial("--scene-out"),
                )
        if args.json:  # {"summary": counts (with "up", "up_source") and timings, "queries": [...]}
            summary = {**result.counts, "timings": result.timings}
            print(dumps({"summary": summary, "queries": [result_json(r) for r in result.query_results]}))
        elif not args.quiet:
            print_results(result.query_results, False)
        if not args.json and not args.quiet:
            print(format_summary(result, args, time.perf_counter() - started))
        flush_stdout()  # a closed or full standard output fails the run before the commit
    if args.interactive:  # the run's files are complete; the session answers in the same viewer
        from search3d_rec.cli.live import interactive_session
        from search3d_rec.gravity import estimate_up

        gravity = estimate_up(result.mesh, [info.cam_to_world for info in result.scan.infos])
        return interactive_session(
            args, config, result, encoder, gravity=gravity, name=result.scan.name, recording_id=recording_id,
            first_index=len(args.query),
        )
    if args.serve:  # after the commit Ctrl-C / SIGTERM are only noted (search3d_rec.interrupts)
        print("serving on 127.0.0.1 — press Ctrl+C to stop", file=sys.stderr)
        interrupts.wait_for_stop()
    return 0


def format_summary(result, args: argparse.Namespace, seconds: float) -> str:
    """Stage timings, counts and the written files."""
    lines = [f"done in {seconds:.1f} s"]
    for name, value in result.timings.items():
        lines.append(f"  {name:<28} {value:7.2f} s")
    for name, value in result.counts.items():
        lines.append(f"  {name:<28} {value}")
    lines += [f"note: {note}" for note in getattr(result, "notes", [])]
    if args.out:
        lines.append(f"recording: {args.out}")
    if args.scene_out:
        lines.append(f"scene:     {args.scene_out}")
    return "\n".join(lines)
