"""Write any `Scan` as a ScanNet-like folder that the `scannet` loader reads back.

Layout (ids are `FrameInfo.index` when unique, else positions; names unpadded):

```
out_dir/
  color/<i>.jpg | <i>.png    RGB (PNG is lossless: exact round trip)
  depth/<i>.png              uint16 millimetres, 0 = invalid (`codecs.depth_to_mm`: beyond 65.535 m → 0)
  pose/<i>.txt               4×4 camera-to-world, full precision; all -inf when the frame has no pose
  intrinsic/intrinsic_color.txt, intrinsic_depth.txt, extrinsic_color.txt, extrinsic_depth.txt (4×4)
  <name>.ply                 mesh, binary PLY, vertex order kept, vertex colours when present
  <name>_gt.npz              per-vertex ground truth arrays + label lists
  scan_info.json             name, source, loader, pose source, per-frame timestamps (ns), metadata
```

The folder is written under a temporary name next to `out_dir` and renamed at the end.
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

import numpy as np

from loaders.export.codecs import depth_mm_and_dropped
from loaders.scan_folder.scannet import GT_ARRAYS, GT_LABELS, SCAN_INFO
from search3d_rec.atomic import atomic_dir
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.jsonable import to_jsonable
from search3d_rec.scan import GroundTruth, Mesh, Scan

log = logging.getLogger("search3d_rec")


def safe_name(name: str) -> str:
    """A file-name-safe version of a scan name ("synthetic:small?seed=1" → "synthetic_small_seed_1")."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_.") or "scan"


def write_ply(path: Path, mesh: Mesh) -> None:
    """Binary little-endian PLY: x y z float, red green blue uchar (if any), faces as uchar-int lists."""
    n, f = mesh.num_vertices, int(mesh.faces.shape[0])
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if mesh.colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    verts = np.empty(n, dtype=fields)
    for k, axis in enumerate("xyz"):
        verts[axis] = mesh.vertices[:, k]
    if mesh.colors is not None:
        for k, ch in enumerate(("red", "green", "blue")):
            verts[ch] = mesh.colors[:, k]
    faces = np.empty(f, dtype=[("n", "u1"), ("v", "<i4", (3,))])
    faces["n"], faces["v"] = 3, mesh.faces
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {'float' if t == '<f4' else 'uchar'} {name}" for name, t in fields]
    header += [f"element face {f}", "property list uchar int vertex_indices", "end_header"]
    with path.open("wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(verts.tobytes())
        fh.write(faces.tobytes())


def write_gt(path: Path, gt: GroundTruth) -> None:
    arrays = {k: np.asarray(getattr(gt, k), dtype=np.int32) for k in GT_ARRAYS}
    labels = {k: np.array(list(getattr(gt, k)), dtype=str) for k in GT_LABELS}
    with path.open("wb") as fh:
        np.savez_compressed(fh, **arrays, **labels)


def _matrix_text(M: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.17g}" for v in row) for row in np.asarray(M, dtype=np.float64)) + "\n"


def _frame_ids(scan: Scan) -> list[int]:
    ids = [int(info.index) for info in scan.infos]
    return ids if len(set(ids)) == len(ids) and min(ids, default=0) >= 0 else list(range(len(scan)))


def _write_frames(scan: Scan, root: Path, ext: str, jpeg_quality: int) -> dict[str, int]:
    """Colour, depth and pose files; returns {id: timestamp ns} of the frames written."""
    import cv2

    params = (
        [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    )
    stamps: dict[str, int] = {}
    skipped: list[str] = []
    far = 0
    for pos, i in enumerate(_frame_ids(scan)):
        try:
            frame = scan[pos]
        except FrameReadError as err:
            skipped.append(str(err))
            continue
        bgr = cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR)
        mm, beyond = depth_mm_and_dropped(frame.depth)
        far += beyond
        if not cv2.imwrite(str(root / "color" / f"{i}.{ext}"), bgr, params):
            raise InputError(f"could not write {root / 'color'}; check free space and permissions")
        cv2.imwrite(str(root / "depth" / f"{i}.png"), mm)
        pose = frame.cam_to_world if frame.cam_to_world is not None else np.full((4, 4), -np.inf)
        (root / "pose" / f"{i}.txt").write_text(_matrix_text(pose))
        stamps[str(i)] = int(frame.timestamp)
    if skipped:
        log.warning("export: skipped %d unreadable frame(s): %s", len(skipped), "; ".join(skipped[:5]))
    if far:
        log.warning("export: %d depth pixel(s) beyond 65.535 m written as 0 (invalid)", far)
    return stamps


def _write_intrinsics(scan: Scan, root: Path) -> None:
    K0 = scan.infos[0].K
    if any(not np.allclose(info.K, K0) for info in scan.infos):
        log.warning("export: intrinsics vary between frames; the ScanNet layout holds one K, wrote frame 0's")
    M = np.eye(4)
    M[:3, :3] = K0
    for name in ("intrinsic_color", "intrinsic_depth"):
        (root / "intrinsic" / f"{name}.txt").write_text(_matrix_text(M))
    for name in ("extrinsic_color", "extrinsic_depth"):
        (root / "intrinsic" / f"{name}.txt").write_text(_matrix_text(np.eye(4)))


def _prepare_target(out: Path, overwrite: bool) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise InputError(
            f"{out} exists and is not empty; choose another folder or allow overwriting (overwrite=True)"
        )
    out.parent.mkdir(parents=True, exist_ok=True)


def export_scan_folder(
    scan: Scan,
    out_dir: str | os.PathLike,
    jpeg_quality: int = 95,
    include_mesh: bool = True,
    include_gt: bool = True,
    color_format: str = "jpg",
    overwrite: bool = False,
) -> Path:
    """Write `scan` in the ScanNet-like layout above; returns the folder. `color_format="png"` is lossless.

    Ground truth is written only with the mesh (it indexes the mesh vertices). Unreadable frames are
    skipped (one warning); any other error removes the temporary folder and leaves `out_dir` untouched.
    """
    if color_format not in ("jpg", "png"):
        raise InputError(f"color_format must be 'jpg' or 'png', got {color_format!r}")
    if not scan.infos:
        raise InputError(f"scan {scan.name!r} has no frames to export")
    out = Path(out_dir)
    _prepare_target(out, overwrite)
    with atomic_dir(out) as tmp:
        for sub in ("color", "depth", "pose", "intrinsic"):
            (tmp / sub).mkdir()
        stamps = _write_frames(scan, tmp, color_format, jpeg_quality)
        if not stamps:
            raise InputError(f"scan {scan.name!r}: no frame could be read, nothing to export")
        _write_intrinsics(scan, tmp)
        name = safe_name(scan.name)
        if include_mesh and scan.mesh is not None:
            write_ply(tmp / f"{name}.ply", scan.mesh)
            if include_gt and scan.gt is not None:
                write_gt(tmp / f"{name}_gt.npz", scan.gt)
        info = {
            "name": scan.name,
            "source": scan.source,
            "loader": scan.loader,
            "pose_source": scan.pose_source,
            "timestamps": stamps,
            "metadata": to_jsonable(scan.metadata, strict=False),
        }
        (tmp / SCAN_INFO).write_text(json.dumps(info, indent=1))
    return out
