"""`search3d-rec train`: train the offline demo encoder on procedural rooms and write its weights (+ JSON).

Renders crops of rooms with seeds >= TRAIN_SEED_START only, trains both towers contrastively, calibrates
the merge threshold on held-out rooms and saves. `--cache FILE.npz` keeps the rendered crops for reruns.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import fields
from pathlib import Path


def add_parser(subparsers) -> None:
    from search3d_rec.cli.training.config import TrainConfig

    p = subparsers.add_parser("train", help="train the offline demo encoder on procedural rooms")
    p.add_argument(
        "--out", type=Path, default=None, help="weights file to write (.safetensors; default: the shipped weights)"
    )
    p.add_argument("--cache", type=Path, default=None, help="npz of rendered crops (reused when present)")
    p.add_argument("--render-only", action="store_true", help="only render (and cache) the training crops")
    for f in fields(TrainConfig):
        flag = f"--{f.name.replace('_', '-')}"
        if isinstance(f.default, bool):  # --bf16 / --no-bf16
            p.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            p.add_argument(flag, dest=f.name, type=type(f.default), default=f.default)
    p.add_argument(
        "--image-size",
        type=int,
        default=None,
        help="crop size of the image tower (default: the shipped towers')",
    )
    p.add_argument(
        "--patch-size",
        type=int,
        default=None,
        help="texture patch size (0: none; default: the shipped towers')",
    )


def run(args: argparse.Namespace) -> int:
    from search3d_rec.cli.training.config import TrainConfig
    from search3d_rec.cli.training.synthetic_crops import CropSet
    from search3d_rec.cli.training.train_demo import build, training_crops
    from search3d_rec.encoders.demo import DEFAULT_WEIGHTS, TowerConfig
    from search3d_rec.outputs import OutputPlan

    args.out = DEFAULT_WEIGHTS if args.out is None else args.out
    towers = TowerConfig()
    args.image_size = towers.image_size if args.image_size is None else args.image_size
    args.patch_size = towers.patch_size if args.patch_size is None else args.patch_size

    if not args.render_only:  # an impossible --out fails now, not after the training (written atomically)
        OutputPlan({"--out": args.out}, inputs=[args.cache] if args.cache else []).prepare().discard()
    tcfg = TrainConfig(**{f.name: getattr(args, f.name) for f in fields(TrainConfig)})
    mcfg = TowerConfig(image_size=args.image_size, patch_size=args.patch_size)
    t0 = time.time()
    data = CropSet.cached(args.cache, lambda: training_crops(tcfg))
    print(f"{len(data)} training crops ({time.time() - t0:.0f} s)")
    if args.render_only:
        return 0
    meta = build(tcfg, mcfg, args.out, data, render_s=time.time() - t0)
    print(
        f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB) in {time.time() - t0:.0f} s; "
        f"merge_threshold {meta['merge_threshold']}"
    )
    return 0
