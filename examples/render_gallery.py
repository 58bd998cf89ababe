"""Render a recording's default tabs to PNGs with Rerun's headless viewer (the README's pictures).

    search3d-rec run synthetic --query "wooden" --query "seat of the armchair" --query "shade of the lamp"
    python examples/render_gallery.py run.rrd --out docs/
    python examples/render_gallery.py run.rrd --out shots/ --all      # every tab

Needs a Vulkan adapter; on a CPU machine `apt-get install mesa-vulkan-drivers libvulkan1` (lavapipe).
"""

from __future__ import annotations

import argparse
import sys

from recorders.rerun import paths as P
from recorders.rerun.gallery import Shot, readme_shots, render_gallery, vulkan_available


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", help="a recording written by `search3d-rec run --out`")
    parser.add_argument("--out", default="docs", help="folder for the PNGs (default: docs)")
    parser.add_argument("--query", type=int, default=1, help="query index for the query picture (default: 1)")
    parser.add_argument("--all", action="store_true", help="also the features and camera tabs")
    parser.add_argument(
        "--max-size", type=int, default=1024, help="longest side in pixels (≤ 1024 is reliable)"
    )
    args = parser.parse_args(argv)
    if not vulkan_available():
        print("error: no Vulkan adapter; install mesa-vulkan-drivers and libvulkan1", file=sys.stderr)
        return 2
    shots = readme_shots(args.rrd, query=args.query)
    if args.all:
        shots += [Shot("features", "viewer_features.png"), Shot("camera", "viewer_camera.png", P.FRAME, 0)]
    try:
        for path in render_gallery(args.rrd, args.out, shots, max_size=args.max_size):
            print(path)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
