"""Write a `Scan` as a Rerun recording the way Rerun's own RGB-D and ARKit examples log a camera, with the
rerun SDK: a Transform3D and a Pinhole on `/world/camera`, the colour below it (`rgb`: EncodedImage JPEG
or a raw Image) and the depth (`depth`: DepthImage, uint16 millimetres with meter 1000 or float32
metres), on a `frame` sequence timeline and a `time` duration timeline. The file is written under a
temporary name and renamed.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.scan import Scan

AXES = {"RDF": np.eye(3), "RUB": np.diag([1.0, -1.0, -1.0])}  # OpenCV camera → camera_xyz axes


def export_rrd(
    scan: Scan,
    path: str | os.PathLike,
    *,
    camera: str = "/world/camera",
    color: str = "jpeg",
    depth: str = "u16",
    camera_xyz: str = "RDF",
    child_from_parent: bool = False,
    timelines: tuple[str, ...] = ("frame", "time"),
    jpeg_quality: int = 95,
    fps: float = 30.0,
) -> Path:
    """`scan` as an .rrd: color "jpeg" (EncodedImage) or "raw" (Image); depth "u16" (mm, meter 1000) or
    "f32" (m, meter 1); camera_xyz "RDF" or "RUB" (poses converted to match); child_from_parent logs
    the inverse transform with relation ChildFromParent."""
    import rerun as rr

    if color not in ("jpeg", "raw") or depth not in ("u16", "f32") or camera_xyz not in AXES:
        raise InputError("color must be jpeg|raw, depth u16|f32, camera_xyz RDF|RUB")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    rec = rr.RecordingStream("search3d-rec-export", recording_id=scan.name or "scan")
    rec.set_log_time_enabled(False)
    rec.reset_time()  # a time context can outlive a stream of the same recording id
    rec.save(str(tmp))
    try:
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        A = AXES[camera_xyz]
        view = rr.ViewCoordinates.RDF if camera_xyz == "RDF" else rr.ViewCoordinates.RUB
        for k, frame in enumerate(scan.iter_frames()):
            if "frame" in timelines:
                rec.set_time("frame", sequence=k)
            if "time" in timelines:
                rec.set_time("time", duration=np.timedelta64(int(round(k * 1e9 / fps)), "ns"))
            if frame.cam_to_world is not None:
                T = np.asarray(frame.cam_to_world, np.float64).copy()
                T[:3, :3] = T[:3, :3] @ A.T  # world ← camera_xyz axes
                if child_from_parent:
                    Ti = np.linalg.inv(T)
                    rec.log(camera, rr.Transform3D(translation=Ti[:3, 3], mat3x3=Ti[:3, :3],
                                                   relation=rr.TransformRelation.ChildFromParent))
                else:
                    from scipy.spatial.transform import Rotation

                    q = Rotation.from_matrix(T[:3, :3]).as_quat()
                    rec.log(camera, rr.Transform3D(translation=T[:3, 3], quaternion=rr.Quaternion(xyzw=q)))
            h, w = frame.depth.shape
            rec.log(camera, rr.Pinhole(image_from_camera=frame.K, resolution=[w, h], camera_xyz=view))
            if color == "jpeg":
                rec.log(f"{camera}/rgb", rr.Image(frame.color).compress(jpeg_quality=jpeg_quality))
            else:
                rec.log(f"{camera}/rgb", rr.Image(frame.color))
            if depth == "u16":
                from loaders.export.codecs import depth_to_mm

                rec.log(f"{camera}/depth", rr.DepthImage(depth_to_mm(frame.depth), meter=1000.0))
            else:
                rec.log(f"{camera}/depth", rr.DepthImage(frame.depth.astype(np.float32), meter=1.0))
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
