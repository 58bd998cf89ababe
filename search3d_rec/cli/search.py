"""`search3d-rec search INDEX --query TEXT`: rank objects or segments of every indexed recording.

Each hit names its recording, id, score, 3D box, the best view's frame index and sensor time, and the
command that opens that recording's answer in the viewer: the recording's `.rrd` (written by
`batch --record`) at that frame, or the scene file's answer as `query` records it.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex

from search3d_rec.jsonable import to_jsonable


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("search", help="search many recordings through an index")
    p.add_argument("index", help="an index folder written by `index build`")
    p.add_argument("--query", action="append", default=[], required=True, help="a text query (repeatable)")
    p.add_argument("--top", type=int, default=20, help="results per query")
    p.add_argument("--level", default="auto", choices=["auto", "object", "segment"])
    p.add_argument(
        "--mode",
        default="avg",
        choices=["avg", "max", "segment"],
        help="segment score: mean (paper) or max of object and segment cosines, or the segment's own",
    )
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--json", action="store_true", help="machine-readable results")


def viewer_command(hit, query: str) -> str:
    """The shell command that shows this hit's answer in the Rerun viewer."""
    rrd = os.path.splitext(hit.scene)[0] + ".rrd"
    if os.path.isfile(rrd) and hit.view_frame >= 0:
        return f"search3d-rec view {shlex.quote(rrd)} --frame {hit.view_frame}"
    return (
        f"search3d-rec query {shlex.quote(hit.scene)} --query {shlex.quote(query)} --level {hit.kind} "
        f"--out answer.rrd && rerun answer.rrd"
    )


def format_time(ns: int) -> str:
    """Sensor time in seconds (UTC date and time when it looks like a Unix epoch stamp)."""
    if ns < 0:
        return "-"
    if ns > 10**18:  # after 2001: an epoch stamp
        import datetime as dt

        return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
    return f"{ns / 1e9:.3f} s"


def run(args: argparse.Namespace) -> int:
    from search3d_rec.encoders import get_encoder
    from search3d_rec.errors import InputError
    from search3d_rec.fleet import FleetIndex, FleetSearcher

    if args.top < 1:
        raise InputError("--top must be at least 1")
    index = FleetIndex.open(args.index)
    encoder = get_encoder(index.encoder_name, device=args.device)
    results = FleetSearcher(index, encoder, mode=args.mode).search(args.query, level=args.level, top=args.top)
    if args.json:
        out = [
            {
                "query": r.query,
                "target": r.target,
                "exact": r.exact,
                "hits": [{**h.__dict__, "view_command": viewer_command(h, r.query)} for h in r.hits],
            }
            for r in results
        ]
        print(json.dumps(to_jsonable(out), indent=2))
        return 0
    for r in results:
        print(_table(r))
    return 0


def _table(result) -> str:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"{result.query!r} ({result.target} level, {'exact' if result.exact else 'IVF-PQ + rerank'})",
        title_justify="left",
    )
    for col in (
        "rank",
        "recording",
        "kind",
        "id",
        "object",
        "score",
        "box min → max (m)",
        "frame",
        "sensor time",
    ):
        table.add_column(
            col, justify="left" if col in ("recording", "kind", "box min → max (m)") else "right"
        )
    lines = []
    for h in result.hits:
        box = (
            "-"
            if any(v != v for v in h.box)
            else " ".join(f"{v:.2f}" for v in h.box[:3]) + " → " + " ".join(f"{v:.2f}" for v in h.box[3:])
        )
        table.add_row(
            str(h.rank + 1),
            h.recording,
            h.kind,
            str(h.id),
            str(h.object_id),
            f"{h.score:.4f}",
            box,
            str(h.view_frame) if h.view_frame >= 0 else "-",
            format_time(h.view_time),
        )
        lines.append(f"  {h.rank + 1}: {viewer_command(h, result.query)}")
    console = Console(width=160, record=True)
    with console.capture() as capture:
        console.print(table)
    return capture.get().rstrip() + "\nopen in the viewer:\n" + "\n".join(lines)
