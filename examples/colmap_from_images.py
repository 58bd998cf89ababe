"""Build a COLMAP model from a scan's colour frames with pycolmap on the CPU (no COLMAP install needed).

    python examples/colmap_from_images.py synthetic:living_room?frames=200 workspace/ --frames 20

Writes workspace/images/*.png, workspace/depth/*.png (the scan's metric depth, uint16 mm, so that
`search3d-rec run workspace/ --opt depth_dir=workspace/depth` can align the model's scale),
workspace/sparse/0 (the largest reconstruction) and prints registration statistics and, when the input
has poses, the camera-centre RMSE after a similarity alignment (`search3d_rec.cli.colmap_sfm`).
"""

from __future__ import annotations

import argparse
import sys

from loaders import open_scan
from search3d_rec.cli.colmap_sfm import camera_centre_rmse, colmap_workspace


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input", help="any search3d-rec input (e.g. synthetic:living_room?frames=200)")
    parser.add_argument("workspace", help="output folder")
    parser.add_argument("--frames", type=int, default=20, help="number of frames to use (evenly spaced)")
    parser.add_argument("--free-intrinsics", action="store_true", help="let COLMAP estimate the intrinsics")
    args = parser.parse_args(argv)
    ws = colmap_workspace(open_scan(args.input), args.workspace, args.frames, args.free_intrinsics)
    model = ws.model
    print(f"registered {model.num_reg_images()}/{ws.frames} images, {model.num_points3D()} points, "
          f"mean reprojection error {model.compute_mean_reprojection_error():.2f} px, {ws.seconds:.1f} s")
    if len(ws.reference) >= 3:
        print(f"camera-centre RMSE after Sim(3) alignment: {camera_centre_rmse(model, ws.reference) * 100:.2f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
