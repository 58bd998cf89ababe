"""Export any input search3d-rec can open as a ScanNet-like scan folder, then check it reads back.

    python examples/export_scan_folder.py synthetic:small out_dir
    python examples/export_scan_folder.py path/to/redwood_folder out_dir --png --max-frames 50

The folder (color/ depth/ pose/ intrinsic/, <name>.ply, <name>_gt.npz, scan_info.json) opens with
`open_scan(out_dir)` (the `scannet` loader) and with other tools that read ScanNet SensReader exports.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from loaders import open_scan
from loaders.export.scan_folder import export_scan_folder
from search3d_rec.errors import InputError
from search3d_rec.inspect import describe_scan, format_description


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input", help="any input open_scan accepts (folder, log, synthetic:<kind>)")
    parser.add_argument("out_dir", help="folder to create (must not exist or be empty, unless --overwrite)")
    parser.add_argument("--png", action="store_true", help="lossless PNG colour instead of JPEG")
    parser.add_argument("--jpeg-quality", type=int, default=95)
    parser.add_argument("--max-frames", type=int, default=None, help="export only the first N frames")
    parser.add_argument("--no-mesh", action="store_true", help="leave out the mesh (and ground truth)")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    try:
        scan = open_scan(args.input)
        if args.max_frames:
            scan = scan.with_infos(scan.infos[: args.max_frames])
        start = time.perf_counter()
        out = export_scan_folder(scan, args.out_dir, jpeg_quality=args.jpeg_quality,
                                 include_mesh=not args.no_mesh, color_format="png" if args.png else "jpg",
                                 overwrite=args.overwrite)
        seconds = time.perf_counter() - start
        print(f"wrote {len(scan)} frames to {out} in {seconds:.1f} s")
        print(format_description(describe_scan(open_scan(str(out)))))
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
