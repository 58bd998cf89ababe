"""`search3d-rec query`: answer text queries on a saved scene file (no images needed).

`--interactive` keeps the scene and the encoder loaded and answers question after question at a prompt
(`cli.live`), each answer streamed to a live viewer (`--spawn`, `--connect URL`) and/or to `--out`."""

from __future__ import annotations

import argparse
import contextlib
import os

from search3d_rec.cli.common import DEVICES, LEVELS, MODES, config_option, pipeline_config, print_results
from search3d_rec.cli.live import add_live_options, check_live_options, interactive_session
from search3d_rec.errors import InputError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("query", help="answer text queries on a saved scene file (no images needed)")
    p.add_argument("scene", help="a .s3d scene file written by `run`")
    p.add_argument("--query", action="append", default=[], help="a text query (repeatable)")
    p.add_argument("--out", default="", help="Rerun recording of the answers")
    add_live_options(p)
    p.add_argument("--encoder", default=None, help="encoder spec (default: the one the scene was built with)")
    config_option(p, "--device", "device", "where the encoder runs", choices=DEVICES)
    config_option(p, "--level", "level", "query level", choices=LEVELS)
    config_option(p, "--mode", "search_mode", "segment score (see `run --help`)", choices=MODES)
    config_option(p, "--top", "top", "results per query", type=int)
    p.add_argument("--json", action="store_true", help="machine-readable results")


def run(args: argparse.Namespace) -> int:
    from search3d_rec.cli.checks import check_queries, check_top
    from search3d_rec.cli.console import flush_stdout
    from search3d_rec.encoders import get_encoder
    from search3d_rec.outputs import OutputPlan
    from search3d_rec.pipeline import answer_queries
    from search3d_rec.scenefile import check_encoder, load_scene

    config = pipeline_config(args, encoder="auto")
    check_top(config.top)
    if not args.query and not args.interactive:
        raise InputError("give at least one --query, or --interactive to ask questions at a prompt")
    check_queries(args.query)
    check_live_options(args)
    plan = OutputPlan({"--out": args.out}, inputs=[args.scene])
    if not os.path.exists(args.scene):
        raise InputError(
            f"scene file {args.scene} not found; write one with `search3d-rec run INPUT --scene-out {args.scene}`"
        )
    scene = load_scene(args.scene)
    encoder = get_encoder(args.encoder or scene.encoder_name, device=config.device)
    check_encoder(scene, encoder)
    for q in args.query:
        encoder.check_query(q)
    if args.interactive:
        return interactive_session(args, config, scene, encoder, plan=plan, queries=args.query)
    recorder = None
    with plan:
        if args.out:
            from recorders.rerun import RerunRecorder

            recorder = RerunRecorder(args.out, partial=plan.partial("--out"))
        with recorder or contextlib.nullcontext():  # the recorder closes on success, aborts on failure
            if recorder is not None:
                recorder.on_geometry(scene.mesh, "scene file")
            results = answer_queries(
                scene.hierarchy,
                encoder,
                args.query,
                level=config.level,
                mode=config.search_mode,
                top=config.top,
                mesh=scene.mesh,
                recorder=recorder,
            )
        print_results(results, args.json)
        flush_stdout()  # a closed or full standard output fails the command before the commit
    return 0
