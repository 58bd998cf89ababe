"""Calibrate an encoder's semantic-merging threshold on fused segment features of held-out synthetic rooms.

    python examples/calibrate_merge_threshold.py --encoder demo --seeds 500 501 502 [--write]

The same as `search3d-rec calibrate` (see `search3d_rec.cli.calibrate`).
"""

import sys

from search3d_rec.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["calibrate", *sys.argv[1:]]))
