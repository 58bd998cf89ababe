"""`search3d-rec eval synthetic --geometry fused [--sensor kinect] [--poses kiss-icp]`: the headline path.

Each room is evaluated twice: on its given mesh, and with the mesh dropped, its frames TSDF-fused
(`search3d_rec.eval.fused`) and GT carried to the fused vertices; both tables print side by side.
`--sensor kinect` renders the frames through the depth-camera model, `--poses kiss-icp` estimates the
poses from depth before fusing, `--cache DIR` keeps fused meshes between runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from search3d_rec.errors import InputError
from search3d_rec.eval import synthetic as ev
from search3d_rec.eval.fused import GEOMETRIES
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
        return ev.run(args, encoder)
    if geometry == "given" and poses != "input":
        raise InputError("--poses kiss-icp only changes the fused geometry; add --geometry fused")
    _check(args)
    from loaders import open_scan
    from search3d_rec.eval.fused import fused_room
    from search3d_rec.pipeline import PipelineConfig

    config = PipelineConfig(encoder=args.encoder, objects=args.objects, device=args.device)
    if encoder is None:
        from search3d_rec.encoders import get_encoder

        encoder = get_encoder(args.encoder, device=args.device)
    quiet = getattr(args, "quiet", False) or args.json
    given_rooms, fused_rooms, fusion, gt = [], [], [], None
    for seed in args.seeds:
        scan = open_scan(ev.room_uri(args.kind, seed, args.frames, sensor))
        gt = scan.gt
        given_rooms.append(ev.room_predictions(scan, encoder, config))
        if geometry == "fused":
            started = time.perf_counter()
            if poses == "kiss-icp":
                from loaders.kiss_icp import estimate_poses

                scan = estimate_poses(scan)
            room = fused_room(scan, voxel=args.voxel, cache_dir=args.cache)
            fused_rooms.append(ev.room_predictions(room.scan, encoder, config))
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
    given = {**ev.summarize(given_rooms, gt), "setup": {**setup, "geometry": "given"}}
    doc: dict = {"ours": given}
    if geometry == "fused":
        fused = {**ev.summarize(fused_rooms, gt), "setup": setup}
        info = {"rooms": fusion, "voxel": args.voxel, "transfer_distance": TRANSFER_DISTANCE}
        doc = {"ours": fused, "given_mesh": given, "fusion": info}
    if args.json:
        doc.update(paper=ev.PAPER, paper_source=ev.PAPER_SOURCE)
        print(json.dumps(ev._json_safe(doc), indent=2))
    elif geometry == "fused":
        from search3d_rec.eval.compare import format_comparison

        print(format_comparison(given, doc["ours"], doc["fusion"]))
    else:
        print(ev.format_table(given))
    return 0
