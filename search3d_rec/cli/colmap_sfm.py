"""Structure from motion on a scan's colour frames with pycolmap on the CPU (no COLMAP install needed): a
COLMAP workspace that the COLMAP loader reads back, with the scan's metric depth beside it for scale."""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from search3d_rec.atomic import atomic_dir


def build_model(image_dir: Path, work_dir: Path, K: np.ndarray | None = None):
    """Feature extraction, exhaustive matching and incremental mapping; returns the largest model."""
    import pycolmap

    database = work_dir / "database.db"
    reader = pycolmap.ImageReaderOptions()
    if K is not None:  # known intrinsics: fix them (COLMAP pixel centres are OpenCV's + 0.5)
        reader.camera_model = "PINHOLE"
        reader.camera_params = f"{K[0, 0]},{K[1, 1]},{K[0, 2] + 0.5},{K[1, 2] + 0.5}"
    pycolmap.extract_features(
        database,
        image_dir,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        device=pycolmap.Device.cpu,
    )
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


@dataclass
class Workspace:
    """A written COLMAP workspace: its model, the frames used, reference poses and the mapping time."""

    path: Path
    model: object
    frames: int
    reference: dict[str, np.ndarray]
    seconds: float


def colmap_workspace(
    scan, workspace: str | Path, frames: int = 20, free_intrinsics: bool = False
) -> Workspace:
    """Write workspace/images/*.png, workspace/depth/*.png (metric depth, uint16 mm, so that the COLMAP
    loader can align the model's scale) and workspace/sparse/0 (the largest reconstruction) for `frames`
    evenly spaced frames of `scan`; the folder appears only when complete."""
    positions = np.linspace(0, len(scan) - 1, min(frames, len(scan))).round().astype(int)
    out = Path(workspace)
    with atomic_dir(out) as tmp:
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
        model = build_model(tmp / "images", tmp, None if free_intrinsics else scan.infos[0].K)
        seconds = time.perf_counter() - start
        (tmp / "sparse" / "0").mkdir(parents=True)
        model.write_binary(str(tmp / "sparse" / "0"))
        shutil.rmtree(tmp / "sparse_all", ignore_errors=True)
    return Workspace(out, model, len(positions), reference, seconds)
