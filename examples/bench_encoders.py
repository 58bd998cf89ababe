"""Zero-shot benchmark of an encoder on procedural rooms it never saw (seeds < TRAIN_SEED_START).

    python examples/bench_encoders.py --encoder demo --seeds 0 1 2 3 4

Prints top-1 accuracy of object class (object crops, among all classes), material and colour (object
crops and part crops; all of them and the "clear" ones, where the labelled thing covers at least half the
crop), part name (part crops, among all part names and among that object's parts), and the
encoder's image throughput in crops/s.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from search3d_rec.cli.training.synthetic_crops import CropSet, World, render_crops_parallel
from search3d_rec.cli.training.train_demo import CLEAR_COVERAGE, zero_shot
from search3d_rec.encoders import get_encoder
from search3d_rec.errors import run_script


def crops(seeds: list[int], frames: int, width: int, height: int, cache: Path | None) -> CropSet:
    """Labelled crops of the rooms, as the pipeline would cut them."""
    return CropSet.cached(cache, lambda: render_crops_parallel(seeds, frames=frames, width=width, height=height,
                                                               seed=0, workers=2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--encoder", default="demo", help="auto | demo | siglip[:ID] | openclip:MODEL[:PRETRAINED]")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--cache", type=Path, default=None, help="npz of rendered crops (reused when present)")
    args = ap.parse_args()
    from loaders.synthetic import TRAIN_SEED_START

    if any(s >= TRAIN_SEED_START for s in args.seeds):
        raise SystemExit(f"benchmark seeds must be < {TRAIN_SEED_START} (those are the encoder's training rooms)")
    data = crops(args.seeds, args.frames, args.width, args.height, args.cache)
    enc = get_encoder(args.encoder, device=args.device)
    t0 = time.perf_counter()
    emb = enc.encode_images(list(data.images))
    dt = time.perf_counter() - t0
    res = zero_shot(enc, data, World.load(), emb)
    print(f"encoder {enc.name} on {getattr(enc.device, 'type', enc.device)}; rooms {args.seeds} at {args.width}x{args.height}")
    print(f"  {res['n_object_crops']} object crops ({res['n_object_crops_clear']} clear), "
          f"{res['n_part_crops']} part crops ({res['n_part_crops_clear']} clear: the labelled thing covers "
          f"≥ {100 * CLEAR_COVERAGE:.0f} % of the crop)")
    for key in ("object", "material_object", "material_object_clear", "material_part", "material_part_clear",
                "color_object", "color_object_clear", "color_part", "color_part_clear", "part_all",
                "part_in_object"):
        print(f"  {key:<22} {100 * res[key]:5.1f} %")
    print(f"  throughput             {len(data) / dt:.0f} crops/s")


if __name__ == "__main__":
    run_script(main)
