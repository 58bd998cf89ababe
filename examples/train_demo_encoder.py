"""Train the offline demo encoder on procedural rooms and write its weights (+ a JSON beside them).

    python examples/train_demo_encoder.py --seed 0 --out search3d_rec/encoders/weights/demo_encoder.pt

Renders crops of rooms with seeds >= TRAIN_SEED_START only, trains both towers contrastively, calibrates
the merge threshold on held-out rooms and saves. `--cache FILE.npz` keeps the rendered crops for reruns.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import fields
from pathlib import Path

from search3d_rec.cli.training.synthetic_crops import CropSet
from search3d_rec.cli.training.train_demo import TrainConfig, build, training_crops
from search3d_rec.encoders.demo import TowerConfig
from search3d_rec.errors import run_script


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("search3d_rec/encoders/weights/demo_encoder.pt"))
    ap.add_argument("--cache", type=Path, default=None, help="npz of rendered crops (reused when present)")
    ap.add_argument("--render-only", action="store_true", help="only render (and cache) the training crops")
    for f in fields(TrainConfig):
        flag = f"--{f.name.replace('_', '-')}"
        if isinstance(f.default, bool):  # --bf16 / --no-bf16
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            ap.add_argument(flag, type=type(f.default), default=f.default)
    ap.add_argument("--image-size", type=int, default=TowerConfig.image_size)
    ap.add_argument("--patch-size", type=int, default=TowerConfig.patch_size, help="texture patch (0: none)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    tcfg = TrainConfig(**{f.name: getattr(args, f.name) for f in fields(TrainConfig)})
    mcfg = TowerConfig(image_size=args.image_size, patch_size=args.patch_size)
    t0 = time.time()
    data = CropSet.cached(args.cache, lambda: training_crops(tcfg))
    print(f"{len(data)} training crops ({time.time() - t0:.0f} s)")
    if args.render_only:
        return
    meta = build(tcfg, mcfg, args.out, data, render_s=time.time() - t0)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB) in {time.time() - t0:.0f} s; "
          f"merge_threshold {meta['merge_threshold']}")


if __name__ == "__main__":
    run_script(main)
