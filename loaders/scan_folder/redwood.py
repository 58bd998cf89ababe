"""Redwood / Open3D RGB-D folders: `color/` (or `image/`), `depth/`, a `.log` trajectory, `rgbd.match`.

Detector rule: `depth/` and `color/` or `image/`, no `pose/`, and `trajectory.log`, `odometry.log` or
`rgbd.match` in the folder.

* Poses: `trajectory.log` (or `odometry.log` when only that exists; option `trajectory=` picks a file),
  5-line blocks `id id n` + a row-major 4×4 camera-to-world matrix; block `id` is frame `id`. Without a
  log, frames keep `cam_to_world=None` (a pose estimator can fill them in).
* Pairing: line k of `rgbd.match` (`depth/x.png color/y.jpg`) is frame k; without it, colour and depth
  files are paired by their numeric name.
* Intrinsics: an Open3D camera JSON (`intrinsic_matrix` stored column-major; option `intrinsic=`, else
  the folder's single `camera*.json` / `intrinsic*.json`), else PrimeSense 525/525/319.5/239.5 at 640×480;
  scaled per axis when the images have another size.
* Depth uint16 PNG in millimetres (`depth_scale=1000`); no timestamps: synthesised from ids at `fps`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from loaders.scan_folder.common import (
    DEFAULT_FPS,
    IMAGE_EXTS,
    FolderReader,
    K_from_values,
    Skips,
    as_dir,
    folder_scan,
    probe_size,
    require_frames,
    select,
    synthetic_stamp,
)
from loaders.spec import LoaderSpec
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose, scale_intrinsics

PRIMESENSE = (525.0, 525.0, 319.5, 239.5)  # fx, fy, cx, cy at 640×480
LOG_NAMES = ("trajectory.log", "odometry.log")


def _color_dir(d: Path) -> Path | None:
    return next((d / n for n in ("color", "image") if (d / n).is_dir()), None)


def detect_redwood(uri: str) -> bool:
    d = as_dir(uri)
    if not d or not (d / "depth").is_dir() or _color_dir(d) is None or (d / "pose").is_dir():
        return False
    return any((d / n).is_file() for n in (*LOG_NAMES, "rgbd.match"))


def read_log(path: Path) -> dict[int, np.ndarray]:
    """Redwood `.log`: {frame id: 4×4 camera-to-world} (blocks of an `id id n` line + 4 matrix rows)."""
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) % 5:
        raise InputError(
            f"{path} is not a Redwood .log file (expected blocks of 5 lines, got {len(lines)} lines)"
        )
    poses: dict[int, np.ndarray] = {}
    for b in range(0, len(lines), 5):
        try:
            frame_id = int(lines[b][0])
            T = np.array(lines[b + 1 : b + 5], dtype=np.float64)
        except (ValueError, IndexError):
            raise InputError(f"{path}: block at line {b + 1} is not 'id id n' + a 4x4 matrix") from None
        if T.shape != (4, 4):
            raise InputError(f"{path}: block at line {b + 1} does not hold a 4x4 matrix")
        poses[frame_id] = T
    return poses


def read_camera_json(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """(K, (W, H)) from an Open3D PinholeCameraIntrinsic JSON (column-major `intrinsic_matrix`)."""
    try:
        data = json.loads(path.read_text())
        K = np.array(data["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        return K, (int(data["width"]), int(data["height"]))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(
            f"{path} is not an Open3D camera JSON ({err}); pass intrinsic= another file"
        ) from None


def _pairs(d: Path, color_dir: Path) -> list[tuple[int, Path | None, Path | None]]:
    """(frame id, colour path or None, depth path or None) from rgbd.match or matching file names."""
    match = d / "rgbd.match"
    if match.is_file():
        out = []
        for k, line in enumerate(ln for ln in match.read_text().splitlines() if ln.strip()):
            parts = line.split()
            if len(parts) < 2:
                raise InputError(f"{match}: line {k + 1} is not 'depth/x.png color/y.jpg'")
            depth, color = d / parts[0], d / parts[1]
            out.append((k, color if color.is_file() else None, depth if depth.is_file() else None))
        return out
    colors = {
        int(p.stem): p for p in color_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.stem.isdigit()
    }
    depths = {
        int(p.stem): p for p in (d / "depth").iterdir() if p.suffix.lower() == ".png" and p.stem.isdigit()
    }
    return [(i, colors.get(i), depths.get(i)) for i in sorted(set(colors) | set(depths))]


def _intrinsics(d: Path, intrinsic: str | None, image_wh: tuple[int, int]) -> tuple[np.ndarray, str]:
    path = Path(intrinsic) if intrinsic else None
    if path is None:
        found = sorted({*d.glob("camera*.json"), *d.glob("intrinsic*.json")})
        path = found[0] if len(found) == 1 else None
    if path is None:
        return scale_intrinsics(K_from_values(*PRIMESENSE), (640, 480), image_wh), "PrimeSense default"
    K, wh = read_camera_json(path)
    return scale_intrinsics(K, wh, image_wh), path.name


def _trajectory(d: Path, trajectory: str | None) -> tuple[dict[int, np.ndarray] | None, str]:
    if trajectory:
        path = Path(trajectory) if Path(trajectory).is_absolute() else d / trajectory
        if not path.is_file():
            raise InputError(f"trajectory file {path} not found; pass trajectory= an existing .log file")
        return read_log(path), path.name
    for name in LOG_NAMES:
        if (d / name).is_file():
            return read_log(d / name), name
    return None, ""


def open_redwood(
    path: str,
    trajectory: str | None = None,
    intrinsic: str | None = None,
    depth_scale: float = 1000.0,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float = DEFAULT_FPS,
) -> Scan:
    """Open a Redwood/Open3D folder (see the module docstring for the rules)."""
    d = Path(path)
    color_dir = _color_dir(d)
    if color_dir is None or not (d / "depth").is_dir():
        raise InputError(f"{d} needs color/ (or image/) and depth/ folders for the redwood loader")
    poses, pose_file = _trajectory(d, trajectory)
    pairs = select(_pairs(d, color_dir), stride, max_frames)
    probe = next((p for p in pairs if p[1] and p[2]), None)
    if probe is None:
        raise InputError(f"redwood folder {d} has no frame with both a colour and a depth file")
    wh = probe_size(p[2] for p in pairs if p[1] and p[2])
    K, k_source = _intrinsics(d, intrinsic, wh)

    skips, infos, paths = Skips(), [], {}
    for i, color, depth in pairs:
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        T = poses.get(i) if poses is not None else None
        reason = "missing colour" if color is None else "missing depth" if depth is None else ""
        if not reason and poses is not None:
            reason = "missing pose" if T is None else "" if is_valid_pose(T) else "invalid pose"
        if reason:
            skips.add(reason, str(i))
            continue
        infos.append(FrameInfo(i, synthetic_stamp(i, fps), K.copy(), T, wh[0], wh[1], name=str(i)))
        paths[str(i)] = (color, depth)
    require_frames(infos, "redwood", d, skips)
    skips.report("redwood", d, len(infos))
    metadata = {
        "layout": "redwood",
        "depth_scale": float(depth_scale),
        "intrinsics": k_source,
        "trajectory": pose_file or None,
        "timestamps": f"synthesised from frame ids at {fps:g} Hz",
        "skipped_at_open": skips.count,
    }
    return folder_scan(
        d.name,
        str(d),
        infos,
        FolderReader(paths, depth_scale),
        skips,
        metadata=metadata,
        loader="redwood",
        pose_source=f"redwood {pose_file}" if pose_file else "",
    )


LOADERS = (
    LoaderSpec(
        "redwood",
        detect_redwood,
        open_redwood,
        "Redwood/Open3D RGB-D folder (color/ depth/ trajectory.log)",
        5,
    ),
)
