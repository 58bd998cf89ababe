"""Train the offline demo encoder on procedural rooms and write its weights (+ a JSON beside them).

    python examples/train_demo_encoder.py --seed 0 --out search3d_rec/encoders/weights/demo_encoder.safetensors

The same as `search3d-rec train` (see `search3d_rec.cli.train`).
"""

import sys

from search3d_rec.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["train", *sys.argv[1:]]))
