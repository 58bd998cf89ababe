"""Benchmark the MCAP loader on a long log: peak memory and frames/s.

    python examples/bench_mcap.py --frames 2000 --out bench.mcap

Writes a 640×480 RealSense-style ROS 2 log (JPEG colour, compressedDepth PNG depth, a moving TF chain)
from the 5 Redwood sample frames repeated along a moving trajectory (a synthetic room when the sample is
absent), then reads it back through the loader in a fresh process and reports peak RSS after indexing,
after 10 % of the frames and after all of them (flat = memory does not grow with the log), and frames/s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from loaders import open_scan
from loaders.export.mcap import export_mcap
from search3d_rec.scan import FrameInfo, Scan


def sample_source() -> str:
    root = Path(os.environ.get("S3D_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    redwood = root / "open3d_rgbd"
    return str(redwood) if (redwood / "trajectory.log").exists() else "synthetic:small?seed=1&frames=5"


def long_scan(frames: int) -> Scan:
    """`frames` frames cycling through a short source, each moved 1 cm further along x (at 30 Hz)."""
    base = open_scan(sample_source())
    infos = []
    for i in range(frames):
        src = base.infos[i % len(base)]
        T = np.array(src.cam_to_world, dtype=np.float64)
        T[0, 3] += 0.01 * i
        infos.append(FrameInfo(i, round(i * 1e9 / 30), src.K, T, src.width, src.height, f"{i}"))

    def read(info: FrameInfo):
        frame = base[info.index % len(base)]
        return frame.color, frame.depth

    return Scan("bench", "bench", infos, read)


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def read_back(path: str) -> dict:
    """Index and read every frame; peak RSS at three points."""
    from loaders.mcap.reader import open_mcap

    out = {"rss_start_mb": rss_mb()}
    t = time.perf_counter()
    scan = open_mcap(path)
    out["index_s"] = time.perf_counter() - t
    out["rss_after_index_mb"] = rss_mb()
    t = time.perf_counter()
    n = 0
    for frame in scan:
        n += 1
        if n == len(scan) // 10:
            out["rss_after_10pct_mb"] = rss_mb()
        assert frame.depth.shape == (frame.height, frame.width)
    out["read_s"] = time.perf_counter() - t
    out["rss_after_all_mb"] = rss_mb()
    out["frames"] = n
    out["frames_per_s"] = n / out["read_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--out", default="bench_mcap.mcap")
    ap.add_argument("--depth", choices=["png", "rvl", "raw"], default="png")
    ap.add_argument("--read-only", action="store_true", help="(internal) read the log and print JSON")
    args = ap.parse_args()
    if args.read_only:
        print(json.dumps(read_back(args.out)))
        return

    t = time.perf_counter()
    path = export_mcap(
        long_scan(args.frames),
        args.out,
        compressed=True,
        compressed_depth=None if args.depth == "raw" else args.depth,
    )
    write_s = time.perf_counter() - t
    print(f"wrote {args.frames} frames to {path} ({path.stat().st_size / 1e6:.0f} MB) in {write_s:.1f} s")
    child = subprocess.run(
        [sys.executable, __file__, "--read-only", "--out", str(path)],
        check=True,
        capture_output=True,
        text=True,
    )
    r = json.loads(child.stdout.strip().splitlines()[-1])
    print(
        f"index: {r['index_s']:.1f} s; read {r['frames']} frames in {r['read_s']:.1f} s = {r['frames_per_s']:.0f} "
        f"frames/s (index + read: {r['frames'] / (r['index_s'] + r['read_s']):.0f} frames/s)"
    )
    print(
        f"peak RSS: {r['rss_start_mb']:.0f} MB after imports, {r['rss_after_index_mb']:.0f} MB after indexing, "
        f"{r['rss_after_10pct_mb']:.0f} MB after 10 % of the frames, {r['rss_after_all_mb']:.0f} MB after all"
    )


if __name__ == "__main__":
    main()
