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
    if scan.loader == "mcap":
        from loaders.mcap.describe import describe_mcap

        description["mcap"] = describe_mcap(args.input, **loader_options(args))
    if args.json:
        print(dumps(description))
    else:
        print(format_description(description))
        if "mcap" in description:
            print(format_mcap(description["mcap"]))
    return 0


def format_mcap(d: dict) -> str:
    """The MCAP topics table and the auto-detected topic choice."""
    from search3d_rec.cli.console import one_line

    lines = ["MCAP topics:"]
    for topic in d.get("topics", []):
        lines.append(
            f"  {one_line(topic.get('topic'), 80)}  {one_line(topic.get('type'), 60)}  {topic.get('count')} msgs"
            f"  {topic.get('rate_hz') or 0:.1f} Hz"
        )
    chosen = d.get("chosen") or d.get("auto_detected") or {}
    if chosen:
        lines.append("auto-detected: " + ", ".join(f"{k}={v}" for k, v in chosen.items()))
    return "\n".join(lines)
