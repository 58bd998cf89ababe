"""Export any input as a robot log (MCAP), e.g. a synthetic room as a RealSense-style ROS 2 recording.

    python examples/export_mcap.py "synthetic:small?seed=1&frames=60" room.mcap --compressed --compressed-depth png
    python examples/export_mcap.py path/to/redwood room_foxglove.mcap --profile foxglove
    search3d-rec run room.mcap --query "wooden"

Prints the topic table and what the MCAP loader auto-detects when it reads the file back.
"""

from __future__ import annotations

import argparse

from loaders import open_scan
from loaders.export.mcap import export_mcap
from loaders.mcap.describe import describe_mcap


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input", help="any input open_scan accepts (default loader detection)")
    ap.add_argument("output", help="the .mcap file to write")
    ap.add_argument("--profile", choices=["ros2", "foxglove"], default="ros2")
    ap.add_argument("--compressed", action="store_true", help="JPEG colour")
    ap.add_argument("--compressed-depth", choices=["png", "rvl"], default=None)
    ap.add_argument("--depth-encoding", choices=["16UC1", "32FC1"], default="16UC1")
    ap.add_argument("--no-drift", action="store_true", help="identity map → odom instead of a slow drift")
    args = ap.parse_args()

    scan = open_scan(args.input)
    path = export_mcap(
        scan,
        args.output,
        profile=args.profile,
        compressed=args.compressed,
        compressed_depth=args.compressed_depth,
        depth_encoding=args.depth_encoding,
        drift=not args.no_drift,
    )
    info = describe_mcap(path)
    print(
        f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, {info['messages']} messages, "
        f"{info['duration_s']:.1f} s)"
    )
    for t in info["topics"]:
        print(
            f"  {t['topic']:<58} {t['type']:<32} {t['count']:>6}  {t['rate_hz'] or 0:6.1f} Hz  {t['encoding'] or ''}"
        )
    print("auto-detected:", info["chosen"] or info["problem"])


if __name__ == "__main__":
    main()
