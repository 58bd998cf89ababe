"""`search3d-rec calibrate`: an encoder's semantic-merging threshold from held-out synthetic rooms.

Each room's features are computed once; `search3d_rec.eval.calibration` merges and scores part AP50 per
threshold; the best threshold has the highest mean AP50 (ties: the higher threshold, which merges less).
The paper's 0.13 is SigLIP's; every other encoder needs its own value. `--write` stores the result, with
the sweep, in the demo encoder's weights JSON. Seeds must be < 1000 (not training rooms) and should differ
from the seeds tests and benchmarks report on (0–9).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from search3d_rec.cli.training.merge_calibration import DEFAULT_SEEDS, calibrate
from search3d_rec.errors import InputError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="calibrate an encoder's merge threshold on held-out rooms")
    p.add_argument("--encoder", default="demo")
    p.add_argument(
        "--weights", type=Path, default=None, help="demo encoder weights (.safetensors, or a .pt of earlier versions; default: the shipped ones)"
    )
    p.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    p.add_argument("--kind", default="living_room")
    p.add_argument("--write", action="store_true", help="store the result in the demo weights' JSON")


def run(args: argparse.Namespace) -> int:
    from search3d_rec.cli.training.train_demo import write_meta
    from search3d_rec.encoders import get_encoder
    from search3d_rec.encoders.demo import DEFAULT_WEIGHTS, DemoEncoder

    args.weights = DEFAULT_WEIGHTS if args.weights is None else args.weights
    if any(s >= 1000 or s < 10 for s in args.seeds):
        raise InputError("use held-out seeds between 10 and 999 (--seeds)")
    if args.write and args.encoder != "demo":
        raise InputError("--write stores into the demo encoder's weights; use it with --encoder demo")
    encoder = DemoEncoder(args.weights) if args.encoder == "demo" else get_encoder(args.encoder)
    cal = calibrate(encoder, args.seeds, args.kind)
    print(
        f"neighbour cosines  same part: p10 {cal['same_part_p10']:.3f} p50 {cal['same_part_median']:.3f}   "
        f"different parts: p50 {cal['different_part_median']:.3f} p90 {cal['different_part_p90']:.3f}"
    )
    for r in cal["sweep"]:
        print(
            f"threshold {r['threshold']:.3f}: part AP {100 * r['ap']:.1f}  AP50 {100 * r['ap50']:.1f}  "
            f"AP25 {100 * r['ap25']:.1f}  segments {r['segments']}"
        )
    print(f"best threshold: {cal['threshold']:.3f}")
    if args.write:
        meta_path = args.weights.with_suffix(".json")
        meta = json.loads(meta_path.read_text())
        meta["merge_threshold"] = cal["threshold"]
        meta["merge_calibration_fused"] = cal
        write_meta(args.weights, meta)
        print(f"wrote merge_threshold {cal['threshold']} to {meta_path}")
    return 0
