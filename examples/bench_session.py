"""Latency of an interactive session on the default room's scene, in a fresh process: load the scene and
the encoder, log the scene once, then 30 distinct questions (text encoding + search + recording to an .rrd,
the viewer excluded), the first one reported apart.

    python examples/bench_session.py [--scene room.s3d] [--encoder demo] [--count 30] [--json]

Without --scene the default room (`synthetic`, living room seed 0) is built first with the demo encoder.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="", help="a .s3d scene file (default: build the default room)")
    p.add_argument("--encoder", default="", help="encoder spec (default: the scene's)")
    p.add_argument("--count", type=int, default=30, help="questions asked")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()

    from search3d_rec.cli import bench
    from search3d_rec.cli import main as cli

    with tempfile.TemporaryDirectory(prefix="s3d-session-") as tmp:
        scene = Path(args.scene) if args.scene else Path(tmp) / "room.s3d"
        if not args.scene:
            print("building the default room's scene …", file=sys.stderr)
            if cli(["--quiet", "run", bench.DEFAULT_ROOM, "--encoder", "demo", "--out", "",
                    "--scene-out", str(scene)]) != 0:
                return 1
        from search3d_rec.encoders import get_encoder
        from search3d_rec.scenefile import load_scene

        t0 = time.perf_counter()
        encoder = get_encoder(args.encoder or load_scene(scene).encoder_name)
        encoder_s = time.perf_counter() - t0
        report = {"scene": str(scene) if args.scene else bench.DEFAULT_ROOM, "encoder": encoder.name,
                  "encoder load s": encoder_s}
        report.update(bench.bench_session(scene, encoder, Path(tmp) / "session.rrd", count=args.count))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            print(f"{key:<36} {value:.3f}" if isinstance(value, float) else f"{key:<36} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
