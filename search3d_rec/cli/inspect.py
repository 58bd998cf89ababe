"""`search3d-rec inspect`: what the loader sees (frames, intrinsics, poses, MCAP topics), running nothing."""

from __future__ import annotations

import argparse

from search3d_rec.cli.common import add_input_arguments, dumps, loader_options, open_input
from search3d_rec.errors import InputError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("inspect", help="show what the loader sees, without running anything")
    add_input_arguments(p)
    p.add_argument(
        "--json", action="store_true", help="machine-readable, with every frame's stamp, K and pose"
    )


def run(args: argparse.Namespace) -> int:
    from search3d_rec.inspect import describe_scan, format_description

    try:
        scan = open_input(args)
    except InputError as err:  # a log `run` cannot use still shows what it holds
        from search3d_rec.cli.log_overview import format_overview, unrunnable_log

        overview = unrunnable_log(args.input, args.loader, loader_options(args), err)
        if overview is None:
            raise
        print(dumps(overview) if args.json else format_overview(overview))
        return 0
    description = describe_scan(scan, per_frame=args.json)
    description["runnable"] = True
    from search3d_rec.cli.log_overview import LOG_INDEXERS, describe_robot_log

    if scan.loader in LOG_INDEXERS:
        description["mcap"] = describe_robot_log(args.input, scan.loader, loader_options(args))
    if scan.loader == "rrd":
        from loaders.rrd.reader import describe_rrd

        description["rrd"] = describe_rrd(args.input)
    if args.json:
        print(dumps(description))
    else:
        print(format_description(description))
        if "mcap" in description:
            print(format_mcap(description["mcap"]))
        if "rrd" in description:
            from search3d_rec.cli.log_overview import format_rrd

            print(format_rrd(description["rrd"]))
        print(format_conventions(description.get("metadata") or {}))
    return 0


def format_conventions(meta: dict) -> str:
    """Resolutions, depth units, camera convention and what the loader converted (when it says)."""
    from search3d_rec.cli.console import one_line

    lines = []
    if meta.get("color_resolution") or meta.get("depth_resolution"):
        res = ["x".join(map(str, meta[k])) if meta.get(k) else "-" for k in ("color_resolution", "depth_resolution")]
        lines.append(f"colour / depth  {res[0]} / {res[1]}")
    if meta.get("depth_units"):
        lines.append(f"depth units  {one_line(str(meta['depth_units']))}")
    if meta.get("camera_convention"):
        lines.append(f"camera       {one_line(str(meta['camera_convention']))}")
    for item in meta.get("converted") or []:
        lines.append(f"converted    {one_line(str(item))}")
    return "\n".join(lines)


def format_mcap(d: dict) -> str:
    """The MCAP topics table and the auto-detected topic choice."""
    from search3d_rec.cli.console import one_line

    lines = [f"{d.get('container', 'mcap')} topics:"]
    for topic in d.get("topics", []):
        lines.append(
            f"  {one_line(topic.get('topic'), 80)}  {one_line(topic.get('type'), 60)}  {topic.get('count')} msgs"
            f"  {topic.get('rate_hz') or 0:.1f} Hz"
        )
    chosen = d.get("chosen") or d.get("auto_detected") or {}
    if chosen:
        lines.append("auto-detected: " + ", ".join(f"{k}={v}" for k, v in chosen.items()))
    return "\n".join(lines)
