"""Peak memory of TSDF fusion and of the whole pipeline against the number of frames.

    python examples/bench_memory.py --recording DIR [--frames 50 200 2000] [--pipeline 200] [--room]

A real 640×480 recording (any folder the loaders read, e.g. a Redwood folder) is made as long as asked by
repeating its frames in order (same poses, so the surface is the same and memory should be flat in the
frame count). Every case runs in a fresh process and reports its peak resident set size (ru_maxrss), the
number that matters on a small machine. `--pipeline N` also runs the full pipeline (`search3d-rec run`,
demo encoder, no recording) on N frames; `--room` runs it on the default synthetic room with the recorder.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def repeated(scan, frames: int):
    """The scan's frames repeated in order until there are `frames` of them (indices renumbered)."""
    infos = [
        replace(scan.infos[i % len(scan)], index=i, timestamp=i * 33_333_333, name=f"{i:06d}")
        for i in range(frames)
    ]
    originals = {f"{i:06d}": scan.infos[i % len(scan)] for i in range(frames)}
    return scan.with_infos(infos).with_reader(lambda info: scan.read_pixels(originals[info.name]))


def fuse_case(recording: str, frames: int, voxel: float) -> dict:
    from loaders.registry import open_scan
    from search3d_rec.geometry import fuse_tsdf_with_stats

    scan = repeated(open_scan(recording), frames)
    t = time.perf_counter()
    mesh, stats = fuse_tsdf_with_stats(scan, voxel_size=voxel)
    return {
        "case": f"TSDF {frames} frames, voxel {voxel} m",
        "seconds": round(time.perf_counter() - t, 2),
        "vertices": mesh.num_vertices,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
    }


def export_repeated(recording: str, frames: int, out: Path) -> Path:
    """Write the repeated recording as a scan folder the CLI reads (color/, depth/, pose/, intrinsic)."""
    from loaders.export.scan_folder import export_scan_folder
    from loaders.registry import open_scan

    export_scan_folder(repeated(open_scan(recording), frames), out)
    return out


def run_cli(args: list[str]) -> dict:
    """Peak RSS and wall time of one `search3d-rec` run in a child process."""
    t = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "search3d_rec.cli", "--quiet", *args],
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own peak, not the max over all children
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t
        if proc.returncode:
            err.seek(0)
            raise SystemExit(err.read().decode()[-2000:])
    return {
        "seconds": round(wall, 1),
        "cpu_seconds": round(usage.ru_utime + usage.ru_stime, 1),
        "peak_rss_mb": round(usage.ru_maxrss / 1024),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recording", help="a real RGB-D recording folder")
    ap.add_argument("--frames", type=int, nargs="*", default=[50, 200, 2000])
    ap.add_argument("--voxel", type=float, default=0.02)
    ap.add_argument("--pipeline", type=int, default=0, help="also run the pipeline on this many frames")
    ap.add_argument("--room", action="store_true", help="also run the default synthetic room")
    ap.add_argument("--case", help=argparse.SUPPRESS)  # internal: one fusion case in this process
    args = ap.parse_args()
    if args.case:
        print(json.dumps(fuse_case(args.recording, int(args.case), args.voxel)))
        return
    rows = []
    for n in args.frames if args.recording else []:
        cmd = [
            sys.executable,
            __file__,
            "--recording",
            args.recording,
            "--voxel",
            str(args.voxel),
            "--case",
            str(n),
        ]
        rows.append(json.loads(subprocess.run(cmd, capture_output=True, check=True, text=True).stdout))
        print(rows[-1], flush=True)
    if args.pipeline and args.recording:
        with tempfile.TemporaryDirectory() as tmp:
            folder = export_repeated(args.recording, args.pipeline, Path(tmp) / "rec")
            row = {
                "case": f"pipeline, {args.pipeline} real frames",
                **run_cli(["run", str(folder), "--out", "", "--scene-out", ""]),
            }
        print(row, flush=True)
    if args.room:
        with tempfile.TemporaryDirectory() as tmp:
            rrd = str(Path(tmp) / "room.rrd")
            row = {
                "case": "pipeline, default room, recorder on",
                **run_cli(["run", "synthetic", "--query", "a chair", "--out", rrd, "--scene-out", ""]),
            }
        print(row, flush=True)


if __name__ == "__main__":
    main()
