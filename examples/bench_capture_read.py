"""Reading speed of the capture loaders: frames per second delivered (decoded, registered, fitted) per format.

    python examples/bench_capture_read.py [--frames 120] [--width 640] [--height 480] [--room KIND] [--dir DIR]

A procedural room is rendered once (`--frames` / 4 distinct views, repeated) and written in every format by
`loaders.export.captures`; then each file is opened (indexing time) and every frame is read in order, and
every 5th frame (what `run` samples by default). Colour is 640×480 in every format; depth is at the
sensor's usual resolution for the iPhone formats (256×192 for .r3d and ScanNet++, upsampled when read) and
at the colour's for the others. `CPU ms/frame` is the process's CPU time per frame read in order (on a busy
machine the better guide to the rate on a free core: 1000 / it).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--room", default="living_room", help="the procedural room kind (default: living_room)")
    ap.add_argument("--dir", help="where to write the files (default: a temporary folder, removed)")
    args = ap.parse_args(argv)

    from loaders import open_scan
    from loaders.export.captures import (
        export_arkitscenes,
        export_nerfstudio,
        export_r3d,
        export_scannetpp_iphone,
        export_sens,
    )

    views = max(1, args.frames // 4)
    room = open_scan(f"synthetic:{args.room}?seed=0&frames={views}&width={args.width}&height={args.height}")
    room = room.with_frame_cache(range(len(room)), 1 << 40)
    repeated = [room.infos[k % views] for k in range(args.frames)]
    scan = room.with_infos(repeated)
    iphone_depth = (256, round(256 * args.height / args.width))
    root = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="s3d-bench-read-"))
    root.mkdir(parents=True, exist_ok=True)
    writers = [
        (".sens (JPEG, zlib depth)", lambda: export_sens(scan, root / "scene.sens", include_mesh=False)),
        (".r3d (JPEG, LZFSE depth 256×192)", lambda: export_r3d(scan, root / "room.r3d", depth_size=iphone_depth)),
        ("ARKitScenes (PNG)", lambda: export_arkitscenes(scan, root / "arkit")),
        ("ScanNet++ iPhone (H.264, deflate depth 256×192)",
         lambda: export_scannetpp_iphone(scan, root / "spp", depth_size=iphone_depth)),
        ("ScanNet++ iPhone (H.264, LZ4 depth 256×192)",
         lambda: export_scannetpp_iphone(scan, root / "spp_lz4", depth_size=iphone_depth, depth_format="lz4")),
        ("nerfstudio (JPEG, PNG depth)", lambda: export_nerfstudio(scan, root / "ns")),
    ]
    print(f"{args.frames} frames, colour {args.width}x{args.height}")
    print(f"{'format':<50} {'file MB':>8} {'open s':>7} {'all fps':>8} {'CPU ms/frame':>13} {'every 5th fps':>14}")
    try:
        for label, write in writers:
            path = write()
            size = sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file()) if Path(path).is_dir() \
                else Path(path).stat().st_size
            t0 = time.perf_counter()
            loaded = open_scan(str(path))
            opened = time.perf_counter() - t0
            t0, c0 = time.perf_counter(), time.process_time()
            n = sum(1 for _ in loaded.iter_frames())
            fps_all = n / (time.perf_counter() - t0)
            cpu_ms = 1000 * (time.process_time() - c0) / n
            positions = list(range(0, len(loaded), 5))
            fresh = open_scan(str(path))
            t0 = time.perf_counter()
            m = sum(1 for _ in fresh.iter_frames(positions))
            fps_step = m / (time.perf_counter() - t0)
            print(f"{label:<50} {size / 1e6:8.1f} {opened:7.2f} {fps_all:8.1f} {cpu_ms:13.2f} {fps_step:14.1f}")
    finally:
        if not args.dir:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
