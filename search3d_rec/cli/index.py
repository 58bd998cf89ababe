"""`search3d-rec index build|add|info`: one vector index over the objects and segments of many scene files.

search3d-rec index build scenes/*.s3d --out fleet.index
search3d-rec index add fleet.index new/*.s3d

Writers (build over an existing index, add) take the index's lock; a second one waits up to --lock-wait
seconds, then gives up with "index is being updated by process N" (exit 2).
"""

from __future__ import annotations

import argparse
import glob
import math

from search3d_rec.errors import InputError
from search3d_rec.fleet.lock import DEFAULT_WAIT_S


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("index", help="build or extend a cross-recording index of scene files")
    sub = p.add_subparsers(dest="index_command", required=True, parser_class=type(p))
    b = sub.add_parser("build", help="a new index of scene files (replaces --out when it is an index)")
    b.add_argument("scenes", nargs="+", help=".s3d files or globs")
    b.add_argument("--out", default="fleet.index", help="index folder to write")
    b.add_argument(
        "--exact-below",
        type=int,
        default=None,
        help="rows below which a table is searched exactly (default: the measured crossover)",
    )
    a = sub.add_parser("add", help="append scene files to an index (unchanged ones are skipped)")
    a.add_argument("index", help="an index folder written by `index build`")
    a.add_argument("scenes", nargs="+", help=".s3d files or globs")
    for p_ in (b, a):
        p_.add_argument(
            "--lock-wait",
            type=float,
            default=DEFAULT_WAIT_S,
            metavar="SECONDS",
            help="how long to wait while another process updates the index (default: %(default)g)",
        )
    i = sub.add_parser("info", help="what an index holds")
    i.add_argument("index")


def scene_paths(patterns: list[str]) -> list[str]:
    """Scene files from paths and globs (sorted per glob); a glob that matches nothing is an error."""
    out: list[str] = []
    for pattern in patterns:
        if glob.has_magic(pattern):
            hits = sorted(glob.glob(pattern))
            if not hits:
                raise InputError(f"{pattern}: no scene file matches; write them with `search3d-rec batch`")
            out.extend(hits)
        else:
            out.append(pattern)
    return list(dict.fromkeys(out))


def run(args: argparse.Namespace) -> int:
    from search3d_rec.fleet import EXACT_BELOW, FleetIndex, add_scenes, build_index

    if args.index_command in ("build", "add") and not (
        math.isfinite(args.lock_wait) and args.lock_wait >= 0
    ):
        raise InputError(f"--lock-wait must be a number of seconds >= 0, got {args.lock_wait:g}")
    if args.index_command == "build":
        exact_below = EXACT_BELOW if args.exact_below is None else args.exact_below
        if exact_below < 0:
            raise InputError("--exact-below must be >= 0")
        index = build_index(
            scene_paths(args.scenes), args.out, exact_below=exact_below, lock_wait_s=args.lock_wait
        )
        print(_info(index))
    elif args.index_command == "add":
        added, skipped = add_scenes(args.index, scene_paths(args.scenes), lock_wait_s=args.lock_wait)
        print(f"added {added} scene(s), {skipped} already indexed")
        print(_info(FleetIndex.open(args.index)))
    else:
        print(_info(FleetIndex.open(args.index)))
    return 0


def _info(index) -> str:
    ann = ", ".join(
        f"{k}: IVF-PQ {v['nlist']} lists over {v['rows']} rows" for k, v in index.manifest["ann"].items()
    )
    return (
        f"{index.folder}: {len(index.recordings)} recordings, {index.rows('objects')} objects, "
        f"{index.rows('segments')} segments, encoder {index.encoder_name} (dim {index.dim}); "
        f"{ann or 'exact search (small index)'}"
    )
