"""Export any input as a capture file or dataset layout: ScanNet .sens, Record3D .r3d, an ARKitScenes raw
video folder, a ScanNet++ iPhone folder or a nerfstudio transforms.json with depth.

    python examples/export_capture.py "synthetic:living_room?seed=0&width=320&height=240&frames=60" \
        room.r3d --format r3d --y-up --depth-size 128x96
    search3d-rec inspect room.r3d
    search3d-rec run room.r3d --query "wooden"

`--y-up` rotates the world so that +y is up (ARKit's convention); `--depth-size` stores depth at a lower
resolution than colour, as phone LiDAR does. Prints what the loader sees when it reads the output back.
"""

from __future__ import annotations

import argparse

FORMATS = ("sens", "r3d", "arkitscenes", "scannetpp", "nerfstudio")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input", help="any input open_scan accepts")
    ap.add_argument("output", help="file (.sens, .r3d) or folder (the other formats) to write")
    ap.add_argument("--format", choices=FORMATS, required=True)
    ap.add_argument("--y-up", action="store_true", help="rotate the world so that +y is up (ARKit-like)")
    ap.add_argument("--depth-size", help="store depth at WxH (default: the colour size)")
    args = ap.parse_args(argv)

    from loaders import open_scan
    from loaders.captures.common import parse_size
    from loaders.export import captures as ex
    from search3d_rec.inspect import describe_scan, format_description

    scan = open_scan(args.input)
    scan = scan.with_frame_cache(range(len(scan)), 1 << 40)  # every writer reads each frame once
    world = ex.Z_UP_TO_Y_UP if args.y_up else None
    depth_size = None
    if args.depth_size:
        depth_size = parse_size(args.depth_size, scan.resolution, scan.resolution)
    writers = {
        "sens": lambda: ex.export_sens(scan, args.output, depth_size=depth_size, world=world),
        "r3d": lambda: ex.export_r3d(scan, args.output, depth_size=depth_size, world=world),
        "arkitscenes": lambda: ex.export_arkitscenes(scan, args.output, depth_size=depth_size, world=world),
        "scannetpp": lambda: ex.export_scannetpp_iphone(scan, args.output, depth_size=depth_size, world=world),
        "nerfstudio": lambda: ex.export_nerfstudio(scan, args.output, depth_size=depth_size, world=world),
    }
    path = writers[args.format]()
    print(f"wrote {path}")
    print(format_description(describe_scan(open_scan(str(path)))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
