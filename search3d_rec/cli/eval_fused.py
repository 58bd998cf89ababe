"""`search3d-rec eval synthetic --geometry fused [--sensor kinect] [--poses kiss-icp]`: the headline path.

Each room is evaluated twice: on its given mesh, and with the mesh dropped, its frames TSDF-fused
(`search3d_rec.eval.fused`) and GT carried to the fused vertices; both tables print side by side.
`--sensor kinect` renders the frames through the depth-camera model, `--poses kiss-icp` estimates the
poses from depth before fusing, `--cache DIR` keeps fused meshes between runs.
"""

from __future__ import annotations

import argparse
import sys
import time

from search3d_rec.cli import eval as ev
from search3d_rec.cli.common import dumps, render_table
from search3d_rec.errors import InputError
from search3d_rec.eval.fused import GEOMETRIES
from search3d_rec.eval.synthetic import room_predictions, summarize
from search3d_rec.eval.transfer import TRANSFER_DISTANCE


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--geometry",
        choices=GEOMETRIES,
        default="given",
        help="given: the rooms' meshes; fused: drop them, TSDF-fuse the frames (both are reported)",
    )
    p.add_argument(
        "--sensor",
        choices=["clean", "kinect"],
        default="clean",
        help="render frames exactly (clean) or through the Kinect-like noise model",
    )
    p.add_argument(
        "--poses",
        choices=["input", "kiss-icp"],
        default="input",
        help="poses for fusion: the rooms' own, or estimated from depth with KISS-ICP",
    )
    p.add_argument("--voxel", type=float, default=0.02, help="TSDF voxel size in metres (fused geometry)")
    p.add_argument("--cache", default=None, help="folder that keeps fused meshes between runs")


def _check(args: argparse.Namespace) -> None:
    from loaders.synthetic import TRAIN_SEED_START

    bad = [s for s in args.seeds if not 0 <= s < TRAIN_SEED_START]
    if bad:
        raise InputError(
            f"seeds must lie in [0, {TRAIN_SEED_START}) (seeds from {TRAIN_SEED_START} on are the "
            f"demo encoder's training rooms); got {bad}"
        )
    if args.frames is not None and args.frames < 1:
        raise InputError("--frames must be at least 1")
    if not 0.005 <= args.voxel <= 0.2:
        raise InputError(f"--voxel must be between 0.005 and 0.2 m, got {args.voxel}")


def run(args: argparse.Namespace, encoder=None) -> int:
    """Evaluate on the given and (with --geometry fused) the fused meshes; print both tables or JSON."""
    geometry = getattr(args, "geometry", "given")
    sensor, poses = getattr(args, "sensor", "clean"), getattr(args, "poses", "input")
    if geometry == "given" and sensor == "clean" and poses == "input":
        return ev.run(args, encoder)  # the plain benchmark
    if geometry == "given" and poses != "input":
        raise InputError("--poses kiss-icp only changes the fused geometry; add --geometry fused")
    _check(args)
    from loaders import open_scan
    from search3d_rec.eval.fused import fused_room
    from search3d_rec.pipeline import PipelineConfig

    config = PipelineConfig(encoder=args.encoder, objects=args.objects, device=args.device)
    vocabulary = ev.synthetic_vocabulary()
    if encoder is None:
        from search3d_rec.encoders import get_encoder

        encoder = get_encoder(args.encoder, device=args.device)
    quiet = getattr(args, "quiet", False) or args.json
    given_rooms, fused_rooms, fusion, gt = [], [], [], None
    for seed in args.seeds:
        scan = open_scan(ev.room_uri(args.kind, seed, args.frames, sensor))
        gt = scan.gt
        given_rooms.append(room_predictions(scan, encoder, config, vocabulary))
        if geometry == "fused":
            started = time.perf_counter()
            if poses == "kiss-icp":
                from loaders.kiss_icp import estimate_poses

                scan = estimate_poses(scan)
            room = fused_room(scan, voxel=args.voxel, cache_dir=args.cache)
            fused_rooms.append(room_predictions(room.scan, encoder, config, vocabulary))
            fusion.append(
                {
                    "name": scan.source,
                    "vertices": room.scan.mesh.num_vertices,
                    "cached": room.cached,
                    "labelled": room.labelled_fraction,
                    "seconds": time.perf_counter() - started - fused_rooms[-1].seconds,
                }
            )
        if not quiet:
            print(f"evaluated {scan.source}", file=sys.stderr)
    setup = {
        "kind": args.kind,
        "seeds": list(args.seeds),
        "frames": args.frames,
        "sensor": sensor,
        "poses": poses,
        "geometry": geometry,
        "encoder": getattr(encoder, "name", args.encoder),
        "objects": args.objects,
    }
    given = {**summarize(given_rooms, gt, vocabulary), "setup": {**setup, "geometry": "given"}}
    doc: dict = {"ours": given}
    if geometry == "fused":
        fused = {**summarize(fused_rooms, gt, vocabulary), "setup": setup}
        info = {"rooms": fusion, "voxel": args.voxel, "transfer_distance": TRANSFER_DISTANCE}
        doc = {"ours": fused, "given_mesh": given, "fusion": info}
    if args.json:
        doc.update(paper=ev.PAPER, paper_source=ev.PAPER_SOURCE)
        print(dumps(doc))
    elif geometry == "fused":
        print(format_comparison(given, doc["ours"], doc["fusion"]))
    else:
        print(ev.format_table(given))
    return 0


def comparison_rows(given: dict, fused: dict) -> list[tuple[str, str, str, str, str]]:
    """(section, metric, given, fused, paper) rows in the given table's order; a metric only one
    geometry has (a retrieval query whose class survives in one mesh only) shows "–" in the other."""
    rows: dict[tuple[str, str], list[str]] = {}
    for column, summary in enumerate((given, fused)):
        for section, metric, ours, paper in ev.table_rows(summary):
            rows.setdefault((section, metric), ["–", "–", paper])[column] = ours
    return [(section, metric, *values) for (section, metric), values in rows.items()]


def format_comparison(given: dict, fused: dict, fusion: dict | None = None) -> str:
    """One rich table: given-mesh and fused-mesh numbers (percent) beside the paper's."""
    from rich.table import Table

    setup = fused.get("setup", {})
    title = (
        f"Search3D on synthetic {setup.get('kind', '')} rooms, seeds {setup.get('seeds', '')}, sensor "
        f"{setup.get('sensor', 'clean')}, poses {setup.get('poses', 'input')}, encoder "
        f"{setup.get('encoder', '')}, objects {setup.get('objects', '')} (percent)"
    )
    table = Table(title=title, title_justify="left")
    for name in ("metric", "given mesh", "fused mesh", ev.PAPER_SOURCE):
        table.add_column(name, justify="left" if name == "metric" else "right")
    section = None
    for sec, metric, a, b, paper in comparison_rows(given, fused):
        if sec != section:
            if section is not None:
                table.add_section()
            table.add_row(f"[bold]{sec}[/bold]", "", "", "")
            section = sec
        table.add_row(metric, a, b, paper)
    lines = [render_table(table, 150)]
    for name, s in (("given", given), ("fused", fused)):
        rooms = ", ".join(
            f"{r['name']}: {r['objects']} objects, {r['segments']}→{r['segments after merging']} segments, "
            f"{r['seconds']:.0f} s"
            for r in s.get("rooms", [])
        )
        lines.append(f"{name}: {rooms}")
    if fusion:
        done = ", ".join(
            f"{r['name']}: {r['vertices']} vertices, {100 * r['labelled']:.1f} % labelled, {r['seconds']:.0f} s"
            + (" (cached)" if r["cached"] else "")
            for r in fusion["rooms"]
        )
        lines.append(
            f"fusion: {done}; GT carried by nearest GT vertex within {100 * fusion['transfer_distance']:.0f} cm"
        )
    return "\n".join(lines)
