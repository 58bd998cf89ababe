"""Build a COLMAP model from a scan's colour frames with pycolmap on the CPU (no COLMAP install needed).

    python examples/colmap_from_images.py synthetic:living_room?frames=200 workspace/ --frames 20

Writes workspace/images/*.png, workspace/depth/*.png (the scan's metric depth, uint16 mm, so that
`search3d-rec run workspace/ --opt depth_dir=workspace/depth` can align the model's scale),
workspace/sparse/0 (the largest reconstruction) and prints registration statistics and, when the input
has poses, the camera-centre RMSE after a similarity alignment.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def build_model(image_dir: Path, work_dir: Path, K: np.ndarray | None = None):
    """Feature extraction, exhaustive matching and incremental mapping; returns the largest model."""
    import pycolmap

    database = work_dir / "database.db"
    reader = pycolmap.ImageReaderOptions()
    if K is not None:  # known intrinsics: fix them (COLMAP pixel centres are OpenCV's + 0.5)
        reader.camera_model = "PINHOLE"
        reader.camera_params = f"{K[0, 0]},{K[1, 1]},{K[0, 2] + 0.5},{K[1, 2] + 0.5}"
    pycolmap.extract_features(database, image_dir, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(database, device=pycolmap.Device.cpu)
    options = pycolmap.IncrementalPipelineOptions()
    if K is not None:
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
    models = pycolmap.incremental_mapping(database, image_dir, work_dir / "sparse_all", options=options)
    if not models:
        raise RuntimeError("COLMAP registered no model; use frames with more overlap and texture")
    # incremental_mapping may return spurious small models next to the real one: take the largest.
    return max(models.values(), key=lambda r: r.num_reg_images())


def camera_centre_rmse(model, reference: dict[str, np.ndarray]) -> float:
    """RMSE (m) of model camera centres after a similarity alignment to reference camera-to-world poses."""
    from loaders.kiss_icp import align_umeyama

    est, ref = [], []
    for image in model.images.values():
        if image.has_pose and image.name in reference:
            est.append(image.projection_center())
            ref.append(reference[image.name][:3, 3])
    est, ref = np.asarray(est), np.asarray(ref)
    R, t, s = align_umeyama(est, ref, with_scale=True)
    aligned = s * est @ R.T + t
    return float(np.sqrt(np.mean(np.sum((aligned - ref) ** 2, axis=1))))


def main(argv: list[str] | None = None) -> int:
    from loaders import open_scan

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input", help="any search3d-rec input (e.g. synthetic:living_room?frames=200)")
    parser.add_argument("workspace", help="output folder")
    parser.add_argument("--frames", type=int, default=20, help="number of frames to use (evenly spaced)")
    parser.add_argument("--free-intrinsics", action="store_true", help="let COLMAP estimate the intrinsics")
    args = parser.parse_args(argv)

    scan = open_scan(args.input)
    positions = np.linspace(0, len(scan) - 1, min(args.frames, len(scan))).round().astype(int)
    out = Path(args.workspace)
    tmp = Path(tempfile.mkdtemp(prefix=".colmap-", dir=out.parent if out.parent.exists() else None))
    (tmp / "images").mkdir()
    (tmp / "depth").mkdir()
    reference = {}
    for position in positions:
        frame = scan[int(position)]
        name = f"{frame.index:06d}.png"
        cv2.imwrite(str(tmp / "images" / name), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(tmp / "depth" / name), np.round(frame.depth * 1000).astype(np.uint16))
        if frame.cam_to_world is not None:
            reference[name] = frame.cam_to_world
    start = time.perf_counter()
    model = build_model(tmp / "images", tmp, None if args.free_intrinsics else scan.infos[0].K)
    seconds = time.perf_counter() - start
    (tmp / "sparse" / "0").mkdir(parents=True)
    model.write_binary(str(tmp / "sparse" / "0"))
    shutil.rmtree(tmp / "sparse_all", ignore_errors=True)
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    print(f"registered {model.num_reg_images()}/{len(positions)} images, {model.num_points3D()} points, "
          f"mean reprojection error {model.compute_mean_reprojection_error():.2f} px, {seconds:.1f} s")
    if len(reference) >= 3:
        print(f"camera-centre RMSE after Sim(3) alignment: {camera_centre_rmse(model, reference) * 100:.2f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
