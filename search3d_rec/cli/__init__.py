"""`search3d-rec`: run the Search3D pipeline on a recording, query a saved scene, inspect inputs.

Exit codes: 0 done; 2 bad input or usage (one line on stderr, no traceback); 1 internal error (traceback
only with --debug).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors on one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InputError(f"{message} (see `{self.prog} --help`)")


def _loader_options(args: argparse.Namespace) -> dict:
    """Loader-specific options from the dedicated flags and repeated `--opt key=value`."""
    options: dict = {}
    for flag in ("rgb_topic", "depth_topic", "camera_info_topic", "world_frame", "pose_topic"):
        value = getattr(args, flag, None)
        if value is not None:
            options[flag] = value
    for item in getattr(args, "opt", None) or []:
        if "=" not in item:
            raise InputError(f"--opt expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        options[key.strip().replace("-", "_")] = _parse_value(value.strip())
    return options


def _parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def _add_input_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="a scan folder, an .mcap file or rosbag2 folder, a COLMAP model, or 'synthetic[:kind?seed=..]'")
    p.add_argument("--loader", help="force a loader by name instead of detecting it from the input")
    p.add_argument("--rgb-topic", dest="rgb_topic", help="MCAP: colour image topic")
    p.add_argument("--depth-topic", dest="depth_topic", help="MCAP: depth image topic")
    p.add_argument("--camera-info-topic", dest="camera_info_topic", help="MCAP: camera info topic")
    p.add_argument("--world-frame", dest="world_frame", help="MCAP: TF frame to express poses in")
    p.add_argument("--pose-topic", dest="pose_topic", help="MCAP: PoseStamped/Odometry topic when there is no TF")
    p.add_argument("--poses", choices=["input", "kiss-icp"], default="input",
                   help="where camera poses come from (kiss-icp: estimate them from depth)")
    p.add_argument("--opt", action="append", metavar="KEY=VALUE", help="any other loader option (repeatable)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="search3d-rec", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    parser.add_argument("--quiet", action="store_true", help="no progress bars or summary")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("run", help="build the hierarchy, record every step to Rerun, answer queries")
    _add_input_arguments(p)
    p.add_argument("--query", action="append", default=[], help="a text query (repeatable)")
    p.add_argument("--out", default="run.rrd", help="Rerun recording to write ('' for none)")
    p.add_argument("--scene-out", default="scene.s3d", help="scene file to write ('' for none)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--spawn", action="store_true", help="open the Rerun viewer")
    view.add_argument("--serve", action="store_true", help="serve the recording on 127.0.0.1 for a viewer")
    p.add_argument("--port", type=int, default=9876, help="port for --serve")
    p.add_argument("--encoder", default="auto", help="auto | siglip[:MODEL_OR_DIR] | openclip:MODEL[:PRETRAINED] | demo")
    p.add_argument("--objects", default="geometric", help="geometric | masks:PATH | gt")
    p.add_argument("--segments2d", default="default", help="default | sam:CHECKPOINT")
    p.add_argument("--frame-step", type=int, default=5, help="use every N-th frame for features")
    p.add_argument("--max-frames", type=int, default=None, help="use at most N input frames")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--level", default="auto", choices=["auto", "object", "segment"], help="query level")
    p.add_argument("--mode", default="avg", choices=["avg", "max", "segment"],
                   help="segment score: mean (paper) or max of the object and segment cosines, or the segment's alone")
    p.add_argument("--no-merge", action="store_true", help="skip semantic merging (ablation)")
    p.add_argument("--top", type=int, default=10, help="results per query")
    p.add_argument("--json", action="store_true", help="print the query results as JSON")

    p = sub.add_parser("query", help="answer text queries on a saved scene file (no images needed)")
    p.add_argument("scene", help="a .s3d scene file written by `run`")
    p.add_argument("--query", action="append", default=[], required=True, help="a text query (repeatable)")
    p.add_argument("--out", default="", help="Rerun recording of the answers")
    p.add_argument("--encoder", default=None, help="encoder spec (default: the one the scene was built with)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--level", default="auto", choices=["auto", "object", "segment"])
    p.add_argument("--mode", default="avg", choices=["avg", "max", "segment"])
    p.add_argument("--top", type=int, default=10)
    p.add_argument("--json", action="store_true", help="machine-readable results")

    p = sub.add_parser("inspect", help="show what the loader sees, without running anything")
    _add_input_arguments(p)
    p.add_argument("--json", action="store_true", help="machine-readable, with every frame's stamp, K and pose")

    from search3d_rec.cli import bench
    from search3d_rec.eval import synthetic as eval_synthetic

    bench.add_arguments(sub.add_parser("bench", help="stage timings, memory and sizes on synthetic rooms"))
    eval_synthetic.add_arguments(sub.add_parser("eval", help="benchmark the method on procedural rooms with ground truth"))
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    logging.basicConfig(level=logging.INFO if debug else logging.WARNING, format="%(levelname)s: %(message)s")
    logging.getLogger("search3d_rec").setLevel(logging.WARNING if "--quiet" in argv else logging.INFO)
    try:
        args = build_parser().parse_args(argv)
        return _dispatch(args)
    except InputError as err:
        print(f"search3d-rec: error: {_one_line(str(err))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("search3d-rec: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the last line of defence: no tracebacks for users
        if debug:
            raise
        print(f"search3d-rec: internal error: {type(err).__name__}: {_one_line(str(err))} "
              "(rerun with --debug for the traceback)", file=sys.stderr)
        return 1


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "inspect":
        return _cmd_inspect(args)
    if args.command == "run":
        return _cmd_run(args)
    if args.command == "query":
        return _cmd_query(args)
    if args.command == "bench":
        from search3d_rec.cli import bench

        return bench.run(args)
    if args.command == "eval":
        from search3d_rec.eval import synthetic as eval_synthetic

        return eval_synthetic.run(args)
    raise InputError(f"unknown command {args.command!r}")


def _open_input(args: argparse.Namespace):
    from loaders import open_scan

    scan = open_scan(args.input, loader=args.loader, **_loader_options(args))
    if args.poses == "kiss-icp":
        from loaders.kiss_icp import estimate_poses
        from loaders.mcap.lidar import scan_lidar

        scan = estimate_poses(scan, lidar=scan_lidar(scan))
    return scan


def _cmd_inspect(args: argparse.Namespace) -> int:
    from search3d_rec.inspect import describe_scan, format_description

    scan = _open_input(args)
    description = describe_scan(scan, per_frame=args.json)
    if scan.loader == "mcap":
        from loaders.mcap.describe import describe_mcap

        description["mcap"] = describe_mcap(args.input, **_loader_options(args))
    if args.json:
        print(json.dumps(description, indent=2, default=_json_default))
    else:
        print(format_description(description))
        if "mcap" in description:
            print(_format_mcap(description["mcap"]))
    return 0


def _format_mcap(d: dict) -> str:
    lines = ["MCAP topics:"]
    for topic in d.get("topics", []):
        lines.append(f"  {topic.get('topic')}  {topic.get('type')}  {topic.get('count')} msgs"
                     f"  {topic.get('rate_hz') or 0:.1f} Hz")
    chosen = d.get("chosen") or d.get("auto_detected") or {}
    if chosen:
        lines.append("auto-detected: " + ", ".join(f"{k}={v}" for k, v in chosen.items()))
    return "\n".join(lines)


def _json_default(value):
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _cmd_run(args: argparse.Namespace) -> int:
    from search3d_rec.pipeline import PipelineConfig, run_pipeline
    from search3d_rec.progress import Progress
    from search3d_rec.recorder import NullRecorder

    if args.frame_step < 1:
        raise InputError("--frame-step must be at least 1")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError("--max-frames must be at least 1")
    config = PipelineConfig(
        encoder=args.encoder,
        objects=args.objects,
        segments2d=args.segments2d,
        frame_step=args.frame_step,
        max_frames=args.max_frames,
        device=args.device,
        merge=not args.no_merge,
        search_mode=args.mode,
        level=args.level,
        top=args.top,
    )
    started = time.perf_counter()
    # Fail fast on an unusable encoder or query before any heavy work.
    from search3d_rec.pipeline import prepare_encoder

    encoder = prepare_encoder(config, args.query)
    scan = _open_input(args)
    recorder = NullRecorder()
    if args.out or args.spawn or args.serve:
        from recorders.rerun import RerunRecorder

        recorder = RerunRecorder(args.out or None, serve=args.serve, spawn=args.spawn, port=args.port)
    with Progress(enabled=not args.quiet) as progress:
        result = run_pipeline(scan, config, recorder=recorder, progress=progress, queries=args.query,
                              encoder=encoder, scene_out=args.scene_out or None)
    recorder.close()
    if args.json:
        print(json.dumps([_result_json(r) for r in result.query_results], indent=2, default=_json_default))
    elif not args.quiet:
        for r in result.query_results:
            print(_format_result(r))
        print(_format_summary(result, args, time.perf_counter() - started))
    if args.serve:
        print("serving on 127.0.0.1 — press Ctrl+C to stop", file=sys.stderr)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0


def _cmd_query(args: argparse.Namespace) -> int:
    from search3d_rec.encoders import get_encoder
    from search3d_rec.pipeline import answer_queries
    from search3d_rec.scenefile import check_encoder, load_scene

    if not os.path.exists(args.scene):
        raise InputError(f"scene file {args.scene} not found; write one with `search3d-rec run INPUT --scene-out {args.scene}`")
    scene = load_scene(args.scene)
    encoder = get_encoder(args.encoder or scene.encoder_name, device=args.device)
    check_encoder(scene, encoder)
    for q in args.query:
        encoder.check_query(q)
    recorder = None
    if args.out:
        from recorders.rerun import RerunRecorder

        recorder = RerunRecorder(args.out)
        recorder.on_geometry(scene.mesh, "scene file")
    results = answer_queries(scene.hierarchy, encoder, args.query, level=args.level, mode=args.mode,
                             top=args.top, mesh=scene.mesh, recorder=recorder)
    if recorder is not None:
        recorder.close()
    if args.json:
        print(json.dumps([_result_json(r) for r in results], indent=2, default=_json_default))
    else:
        for r in results:
            print(_format_result(r))
    return 0


def _result_json(result) -> dict:
    return {
        "query": result.query,
        "target": result.target,
        "hits": [
            {"rank": h.rank, "kind": h.kind, "id": int(h.id), "object_id": int(h.object_id),
             "score": round(float(h.score), 6), "label": h.label}
            for h in result.hits
        ],
    }


def _format_result(result) -> str:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{result.query!r} ({result.target} level)", title_justify="left")
    for column in ("rank", "kind", "id", "object", "score"):
        table.add_column(column, justify="right" if column != "kind" else "left")
    for h in result.hits:
        table.add_row(str(h.rank + 1), h.kind, str(h.id), str(h.object_id), f"{h.score:.4f}")
    console = Console(file=None, width=100, record=True)
    with console.capture() as capture:
        console.print(table)
    return capture.get().rstrip()


def _format_summary(result, args: argparse.Namespace, seconds: float) -> str:
    lines = [f"done in {seconds:.1f} s"]
    for name, value in result.timings.items():
        lines.append(f"  {name:<28} {value:7.2f} s")
    for name, value in result.counts.items():
        lines.append(f"  {name:<28} {value}")
    if args.out:
        lines.append(f"recording: {args.out}")
    if args.scene_out:
        lines.append(f"scene:     {args.scene_out}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
