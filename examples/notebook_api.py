"""The public API in notebook style: build a synthetic room's hierarchy, save it, load it, search it.

    python examples/notebook_api.py [--out room.s3d]

Uses only `from search3d_rec import ...` (plus `loaders.open_scan` to open the procedural room; any
`Scan` works) and the offline demo encoder, so it runs without network or GPU.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from loaders import open_scan
from search3d_rec import PipelineConfig, load_scene, run_pipeline, search


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="synthetic:small?seed=1&frames=10", help="any search3d-rec input")
    ap.add_argument("--out", type=Path, default=None, help="scene file to keep (default: a temporary one)")
    args = ap.parse_args(argv)

    # In a notebook: one cell per step.
    scan = open_scan(args.room)
    config = PipelineConfig(encoder="demo", device="cpu")
    with tempfile.TemporaryDirectory() as tmp:
        scene_path = args.out or Path(tmp) / "room.s3d"
        result = run_pipeline(scan, config, scene_out=str(scene_path))
        print(f"{result.hierarchy.num_objects} objects, {result.hierarchy.num_segments} segments")

        for r in search(result, ["seat of the chair", "wooden"], top=3):
            print(r.query, [(h.kind, h.id, round(h.score, 3)) for h in r.hits])

        scene = load_scene(scene_path)  # no images needed from here on
        best = search(scene, "table", level="object", top=1)[0].hits[0]
        print(f"'table' → object {best.id} (score {best.score:.3f})")


if __name__ == "__main__":
    main()
