"""TUM RGB-D sequences: `rgb.txt`, `depth.txt`, optional `groundtruth.txt` (detector: the first two exist).

* Lists: `timestamp filename` lines, `#` comments; stamps are seconds (kept exact as integer ns).
* RGB is the reference stream. Depth is associated the TUM `associate.py` way: all pairs closer than
  `max_dt` (0.02 s), accepted greedily by increasing |Δt|, each stamp used at most once.
* Pose (`timestamp tx ty tz qx qy qz qw`, camera-to-world of the colour optical centre): interpolated at
  the RGB stamp (lerp + slerp) when both neighbouring samples lie within `pose_max_dt` (0.02 s), else the
  nearest sample within it, else `cam_to_world=None` (the frame is kept; KISS-ICP can estimate it).
* Depth uint16 PNG, 5000 = 1 m (`depth_scale`). Intrinsics: option `intrinsics=(fx, fy, cx, cy)` or
  "fr1" / "fr2" / "fr3" / "ros"; by default picked from `freiburgN` in the folder name, else fr1
  (517.3, 516.5, 318.6, 255.3).
"""

from __future__ import annotations

import re
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from loaders.scan_folder.common import (
    FolderReader,
    K_from_values,
    Skips,
    as_dir,
    folder_scan,
    parse_numbers,
    probe_size,
    require_frames,
    require_paths,
    select,
)
from loaders.spec import LoaderSpec
from loaders.timesync import associate as associate_stamps
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, Scan, scale_intrinsics

TUM_INTRINSICS = {  # fx, fy, cx, cy of the colour camera at 640×480 (TUM RGB-D dataset page)
    "fr1": (517.3, 516.5, 318.6, 255.3),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
    "ros": (525.0, 525.0, 319.5, 239.5),
}


def detect_tum(uri: str) -> bool:
    d = as_dir(uri)
    return bool(d and (d / "rgb.txt").is_file() and (d / "depth.txt").is_file())


def to_ns(stamp: str) -> int:
    """'1305031102.175304' → 1305031102175304000 (exact, no float rounding)."""
    try:
        return int(Decimal(stamp) * 1_000_000_000)
    except InvalidOperation:
        raise ValueError(f"not a timestamp: {stamp!r}") from None


def read_list(path: Path, columns: int) -> list[list[str]]:
    """Rows of a TUM text file with at least `columns` fields (comments and blank lines dropped)."""
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < columns:
            raise InputError(f"{path}: line {n} has {len(parts)} fields, expected {columns}")
        rows.append(parts)
    return rows


def associate(a: np.ndarray, b: np.ndarray, max_dt: float = 0.02) -> list[tuple[int, int]]:
    """Pairs (i, j) of stamps in seconds closer than `max_dt`, nearest-unique (see `loaders.timesync`)."""
    return associate_stamps(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64), max_dt)


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
    return q / np.linalg.norm(q)


def poses_at(stamps: np.ndarray, gt_t: np.ndarray, gt: np.ndarray, max_dt: float) -> list[np.ndarray | None]:
    """Camera-to-world at each stamp from sorted ground truth (t; tx ty tz qx qy qz qw), or None."""
    from scipy.spatial.transform import Rotation

    out: list[np.ndarray | None] = []
    for t in stamps:
        i1 = int(np.searchsorted(gt_t, t, "left"))
        i0 = i1 - 1
        if i1 < len(gt_t) and gt_t[i1] == t:
            p, q = gt[i1, :3], gt[i1, 3:]
        elif 0 <= i0 and i1 < len(gt_t) and t - gt_t[i0] <= max_dt and gt_t[i1] - t <= max_dt:
            a = (t - gt_t[i0]) / (gt_t[i1] - gt_t[i0])
            p, q = (1 - a) * gt[i0, :3] + a * gt[i1, :3], _slerp(gt[i0, 3:], gt[i1, 3:], a)
        else:
            near = [k for k in (i0, i1) if 0 <= k < len(gt_t) and abs(gt_t[k] - t) <= max_dt]
            if not near:
                out.append(None)
                continue
            k = min(near, key=lambda k: abs(gt_t[k] - t))
            p, q = gt[k, :3], gt[k, 3:]
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()  # scalar-last (x, y, z, w)
        T[:3, 3] = p
        out.append(T)
    return out


def _read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """(sorted stamps s, rows (N, 7), number of unusable rows dropped)."""
    rows = read_list(path, 8)
    t = np.array([float(r[0]) for r in rows], dtype=np.float64)
    v = np.array([[float(x) for x in r[1:8]] for r in rows], dtype=np.float64).reshape(-1, 7)
    ok = np.isfinite(v).all(axis=1) & np.isfinite(t) & (np.linalg.norm(v[:, 3:], axis=1) > 1e-9)
    order = np.argsort(t[ok], kind="stable")
    return t[ok][order], v[ok][order], int((~ok).sum())


def _intrinsics(d: Path, intrinsics) -> tuple[np.ndarray, str]:
    if intrinsics is None:
        m = re.search(r"freiburg(\d)", d.resolve().name)
        intrinsics = f"fr{m.group(1)}" if m and f"fr{m.group(1)}" in TUM_INTRINSICS else "fr1"
    if isinstance(intrinsics, str) and intrinsics in TUM_INTRINSICS:
        return K_from_values(*TUM_INTRINSICS[intrinsics]), intrinsics
    if isinstance(intrinsics, str) and not re.search(r"\d", intrinsics):
        raise InputError(
            f"unknown TUM intrinsics {intrinsics!r}; use {', '.join(TUM_INTRINSICS)} or (fx, fy, cx, cy)"
        )
    return K_from_values(*parse_numbers(intrinsics, 4, "TUM intrinsics (fx, fy, cx, cy)")), "given"


def open_tum(
    path: str,
    intrinsics=None,
    depth_scale: float = 5000.0,
    max_dt: float = 0.02,
    pose_max_dt: float = 0.02,
    stride: int = 1,
    max_frames: int | None = None,
) -> Scan:
    """Open a TUM RGB-D sequence (see the module docstring for association and pose rules)."""
    d = Path(path)
    require_paths(d, "TUM RGB-D", ("rgb.txt", "depth.txt"))
    try:
        rgb = sorted(read_list(d / "rgb.txt", 2), key=lambda r: to_ns(r[0]))
        depth = read_list(d / "depth.txt", 2)
        rgb_ns, depth_ns = [to_ns(r[0]) for r in rgb], [to_ns(r[0]) for r in depth]
    except ValueError as err:
        raise InputError(f"{d}: rgb.txt/depth.txt hold a bad timestamp ({err})") from None
    matched = dict(associate(np.array(rgb_ns) / 1e9, np.array(depth_ns) / 1e9, max_dt))
    gt_file = d / "groundtruth.txt"
    gt_t, gt_v, bad_gt = (
        _read_groundtruth(gt_file) if gt_file.is_file() else (np.zeros(0), np.zeros((0, 7)), 0)
    )
    K0, k_source = _intrinsics(d, intrinsics)

    skips, keep = Skips(), []
    for i in select(list(range(len(rgb))), stride, max_frames):
        if max_frames is not None and len(keep) >= int(max_frames):
            break
        color_path = d / rgb[i][1]
        depth_path = d / depth[matched[i]][1] if i in matched else None
        if depth_path is None:
            skips.add(f"no depth within {max_dt:g} s", rgb[i][0])
        elif not color_path.is_file():
            skips.add("missing colour", rgb[i][0])
        elif not depth_path.is_file():
            skips.add("missing depth", rgb[i][0])
        else:
            keep.append((i, color_path, depth_path))
    require_frames(keep, "tum", d, skips)
    skips.report("tum", d, len(keep))
    wh = probe_size(p for _, _, p in keep)
    K = scale_intrinsics(K0, (640, 480), wh)
    poses = poses_at(np.array([rgb_ns[i] for i, _, _ in keep]) / 1e9, gt_t, gt_v, pose_max_dt)
    infos, paths = [], {}
    for (i, color_path, depth_path), T in zip(keep, poses, strict=True):
        name = Path(rgb[i][1]).stem
        infos.append(FrameInfo(i, rgb_ns[i], K.copy(), T, wh[0], wh[1], name=name))
        paths[name] = (color_path, depth_path)
    metadata = {
        "layout": "tum",
        "depth_scale": float(depth_scale),
        "intrinsics": k_source,
        "groundtruth_rows_dropped": bad_gt,
        "skipped_at_open": skips.count,
    }
    posed = sum(T is not None for T in poses)
    return folder_scan(
        d.name,
        str(d),
        infos,
        FolderReader(paths, depth_scale),
        skips,
        metadata=metadata,
        loader="tum",
        pose_source="tum groundtruth.txt" if posed else "",
    )


LOADERS = (
    LoaderSpec(
        "tum", detect_tum, open_tum, "TUM RGB-D sequence folder (rgb.txt, depth.txt, groundtruth.txt)", 5
    ),
)
