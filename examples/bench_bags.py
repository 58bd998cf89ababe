"""Reading speed of the bag loaders (rosbag2 sqlite3 `.db3`, ROS 1 `.bag`) and of `.rrd` input at 640×480
(MCAP with the same content as a reference: every robot log shares one decoder).

    python examples/bench_bags.py --frames 300 --out-dir bench_bags/

Writes the 5 Redwood sample frames (640×480; a synthetic room when the sample is absent) repeated along a
moving trajectory as each format — raw rgb8 + 16UC1 depth, and JPEG colour + compressedDepth PNG — with
rosbags' writers (and the rerun SDK for .rrd), then in a fresh process per file indexes it and reads
every frame through `open_scan` (decoded, registered, as the pipeline gets them), and prints frames/s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from examples.bench_mcap import long_scan  # noqa: E402

VARIANTS = {
    "db3 raw": ("room_raw.db3", dict(fmt="db3")),
    "db3 jpeg+png": ("room_jpeg.db3", dict(fmt="db3", compressed=True, compressed_depth="png")),
    "bag raw": ("room_raw.bag", dict(fmt="bag")),
    "bag jpeg+png": ("room_jpeg.bag", dict(fmt="bag", compressed=True, compressed_depth="png")),
    "bag raw lz4": ("room_lz4.bag", dict(fmt="bag", ros1_compression="lz4")),
    "rrd jpeg+u16": ("room.rrd", dict(fmt="rrd")),
    "mcap jpeg+png": ("room_jpeg.mcap", dict(fmt="mcap", compressed=True, compressed_depth="png")),  # reference
}


def read_back(path: str) -> dict:
    from loaders import loaders, open_scan

    loaders()  # the loader modules' imports (OpenCV, SciPy, …) are not reading
    options = {"timeline": "frame"} if path.endswith(".rrd") else {}
    t, c = time.perf_counter(), time.process_time()
    scan = open_scan(path, **options)
    index_s, index_cpu = time.perf_counter() - t, time.process_time() - c
    t, c = time.perf_counter(), time.process_time()
    n = 0
    for frame in scan:
        n += 1
        assert frame.depth.shape == (frame.height, frame.width) == (480, 640)
    read_s, read_cpu = time.perf_counter() - t, time.process_time() - c
    return {"frames": n, "index_s": index_s, "read_s": read_s, "frames_per_s": n / read_s,
            "frames_per_cpu_s": n / read_cpu, "overall_per_s": n / (index_s + read_s),
            "overall_per_cpu_s": n / (index_cpu + read_cpu)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--out-dir", default="bench_bags")
    ap.add_argument("--only", nargs="*", default=list(VARIANTS), help="variants to run")
    ap.add_argument("--read-only", default=None, help="(internal) read this file and print JSON")
    ap.add_argument("--reuse", action="store_true", help="read files already written to --out-dir")
    args = ap.parse_args()
    if args.read_only:
        print(json.dumps(read_back(args.read_only)))
        return
    from loaders.export.rosbag import export_rosbag
    from loaders.export.rrd import export_rrd

    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scan = long_scan(args.frames)
    print(f"{args.frames} frames at 640×480; reading = open (index) + decode every frame, fresh process each")
    print(f"{'variant':14s} {'file MB':>8s} {'write s':>8s} {'index s':>8s} {'read s':>7s} {'frames/s':>9s} "
          f"{'per CPU-s':>10s} {'incl. index':>12s} {'per CPU-s':>10s}")
    for name in args.only:
        file_name, options = VARIANTS[name]
        path = out / file_name
        options = dict(options)
        fmt = options.pop("fmt")
        t = time.perf_counter()
        if args.reuse and path.exists():
            pass
        elif fmt == "rrd":
            export_rrd(scan, path, timelines=("frame",))
        elif fmt == "mcap":
            from loaders.export.mcap import export_mcap

            export_mcap(scan, path, **options)
        else:
            export_rosbag(scan, path, fmt, **options)
        write_s = time.perf_counter() - t
        child = subprocess.run([sys.executable, __file__, "--read-only", str(path)], check=True,
                               capture_output=True, text=True)
        r = json.loads(child.stdout.strip().splitlines()[-1])
        print(f"{name:14s} {path.stat().st_size / 1e6:8.0f} {write_s:8.1f} {r['index_s']:8.2f} {r['read_s']:7.2f} "
              f"{r['frames_per_s']:9.0f} {r['frames_per_cpu_s']:10.0f} {r['overall_per_s']:12.0f} "
              f"{r['overall_per_cpu_s']:10.0f}")


if __name__ == "__main__":
    main()
