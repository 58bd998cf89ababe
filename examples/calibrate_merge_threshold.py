"""Calibrate an encoder's semantic-merging threshold on fused segment features of held-out synthetic rooms.

    python examples/calibrate_merge_threshold.py --encoder demo --seeds 500 501 502 [--write]

Prints the cosine distribution of neighbouring same-part vs different-part segments and part AP/AP50/AP25
per threshold (see `search3d_rec.cli.calibrate`). `--write` stores the best threshold, with the sweep,
in the demo encoder's weights JSON (`--weights`, default the shipped ones); training
(`examples/train_demo_encoder.py`) already does this. Seeds must be < 1000 (not training rooms) and should
differ from the seeds tests and benchmarks report on (0–9).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from search3d_rec.errors import run_script


def main() -> None:
    from search3d_rec.cli.calibrate import DEFAULT_SEEDS, calibrate
    from search3d_rec.cli.training.train_demo import write_meta
    from search3d_rec.encoders import get_encoder
    from search3d_rec.encoders.demo import DEFAULT_WEIGHTS, DemoEncoder

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encoder", default="demo")
    parser.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="demo encoder weights (.pt)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    parser.add_argument("--kind", default="living_room")
    parser.add_argument("--write", action="store_true", help="store the result in the demo weights' JSON")
    args = parser.parse_args()
    if any(s >= 1000 or s < 10 for s in args.seeds):
        parser.error("use held-out seeds between 10 and 999")
    if args.write and args.encoder != "demo":
        parser.error("--write stores into the demo encoder's weights; use it with --encoder demo")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")

    encoder = DemoEncoder(args.weights) if args.encoder == "demo" else get_encoder(args.encoder)
    cal = calibrate(encoder, args.seeds, args.kind)
    print(f"neighbour cosines  same part: p10 {cal['same_part_p10']:.3f} p50 {cal['same_part_median']:.3f}   "
          f"different parts: p50 {cal['different_part_median']:.3f} p90 {cal['different_part_p90']:.3f}")
    for r in cal["sweep"]:
        print(f"threshold {r['threshold']:.3f}: part AP {100 * r['ap']:.1f}  AP50 {100 * r['ap50']:.1f}  "
              f"AP25 {100 * r['ap25']:.1f}  segments {r['segments']}")
    print(f"best threshold: {cal['threshold']:.3f}")
    if args.write:
        meta_path = args.weights.with_suffix(".json")
        meta = json.loads(meta_path.read_text())
        meta["merge_threshold"] = cal["threshold"]
        meta["merge_calibration_fused"] = cal
        write_meta(args.weights, meta)
        print(f"wrote merge_threshold {cal['threshold']} to {meta_path}")


if __name__ == "__main__":
    run_script(main)
