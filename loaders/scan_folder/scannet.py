"""ScanNet SensReader exports and OpenMask3D processed scenes (the same `pose/ color/ depth/` family).

Both layouts hold `pose/<i>.txt` (4×4 camera-to-world), `color/<i>.jpg|png|jpeg`, `depth/<i>.png` (uint16,
millimetres) with unpadded ids; frames are paired by id, never by sorted position. Detector rule:

* `scannet`     has `intrinsic/intrinsic_depth.txt` (SensReader writes colour and depth intrinsics);
* `openmask3d`  has `intrinsic/intrinsic_color.txt` only; the resolution that K refers to is given by the
  option `intrinsic_resolution=(W, H)` (default: the colour image size).

Colour is resized to the depth resolution and its K scaled per axis. Invalid poses (ScanNet writes all
`-inf` rows) and frames missing a file are skipped and counted. The mesh (`<scene>_vh_clean_2.ply`,
`<scene>.ply`, or the single `*.ply` of the folder) is read in file vertex order. Folders written by
`loaders.export.scan_folder.export_scan_folder` also carry `scan_info.json` (name, timestamps) and `<name>_gt.npz`
(per-vertex ground truth), which are read back when present; without it, ScanNet's own object annotation
(`<scene>.aggregation.json` + `<scene>_vh_clean_2.0.010000.segs.json`) is the ground truth.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from loaders.scan_folder.common import (
    DEFAULT_FPS,
    GT_ARRAYS,
    GT_LABELS,
    IMAGE_EXTS,
    FolderReader,
    K_from_4x4,
    Skips,
    as_dir,
    files_by_id,
    find_mesh,
    folder_scan,
    parse_numbers,
    probe_size,
    read_gt,
    read_matrix,
    require_frames,
    require_paths,
    select,
    synthetic_stamp,
)
from loaders.spec import LoaderSpec
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose, scale_intrinsics

SCAN_INFO = "scan_info.json"
__all__ = ["GT_ARRAYS", "GT_LABELS", "SCAN_INFO", "open_scannet", "open_openmask3d"]


def _has_frame_dirs(d: Path) -> bool:
    return all((d / sub).is_dir() for sub in ("pose", "color", "depth"))


def detect_scannet(uri: str) -> bool:
    d = as_dir(uri)
    return bool(d and _has_frame_dirs(d) and (d / "intrinsic" / "intrinsic_depth.txt").is_file())


def detect_openmask3d(uri: str) -> bool:
    d = as_dir(uri)
    intr = d / "intrinsic" if d else None
    return bool(
        d
        and _has_frame_dirs(d)
        and (intr / "intrinsic_color.txt").is_file()
        and not (intr / "intrinsic_depth.txt").is_file()
    )


def open_scannet(
    path: str,
    intrinsics: str = "color",
    depth_scale: float = 1000.0,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float = DEFAULT_FPS,
    load_mesh: bool = True,
) -> Scan:
    """Open a ScanNet export. `intrinsics="color"` scales intrinsic_color.txt to the depth size (the
    Search3D/OpenMask3D practice); `"depth"` uses intrinsic_depth.txt as is."""
    folder = Path(path)
    if intrinsics not in ("color", "depth"):
        raise InputError(f"intrinsics must be 'color' or 'depth', got {intrinsics!r}")
    name = "intrinsic_color.txt" if intrinsics == "color" else "intrinsic_depth.txt"
    return _open_family(
        folder,
        "scannet",
        name,
        None if intrinsics == "color" else "depth",
        depth_scale,
        stride,
        max_frames,
        fps,
        load_mesh,
        f"{folder.name}_vh_clean_2.ply",
    )


def open_openmask3d(
    path: str,
    intrinsic_resolution: tuple[int, int] | None = None,
    depth_scale: float = 1000.0,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float = DEFAULT_FPS,
    load_mesh: bool = True,
) -> Scan:
    """Open an OpenMask3D scene; K in intrinsic_color.txt refers to `intrinsic_resolution` (W, H)
    (default: the colour image size; ScanNet scenes need (1296, 968)). Replica uses depth_scale=6553.5."""
    folder = Path(path)
    res = None
    if intrinsic_resolution is not None:
        w, h = parse_numbers(intrinsic_resolution, 2, "intrinsic_resolution (W, H)")
        res = (int(w), int(h))
    return _open_family(
        folder,
        "openmask3d",
        "intrinsic_color.txt",
        res,
        depth_scale,
        stride,
        max_frames,
        fps,
        load_mesh,
        f"{folder.name}.ply",
    )


def _open_family(
    folder: Path,
    layout: str,
    intrinsic_file: str,
    k_resolution: tuple[int, int] | str | None,
    depth_scale: float,
    stride: int,
    max_frames: int | None,
    fps: float,
    want_mesh: bool,
    mesh_name: str,
) -> Scan:
    """Shared body: `k_resolution` None = colour size, "depth" = depth size, or an explicit (W, H)."""
    require_paths(folder, layout, ("pose", "color", "depth", f"intrinsic/{intrinsic_file}"))
    M = read_matrix(folder / "intrinsic" / intrinsic_file)
    if M is None:
        raise InputError(f"{folder / 'intrinsic' / intrinsic_file} is missing or not a 4x4 matrix")
    info_json = _read_scan_info(folder)
    stamps = {int(k): int(v) for k, v in info_json.get("timestamps", {}).items()}

    poses = files_by_id(folder / "pose", [".txt"])
    colors = files_by_id(folder / "color", IMAGE_EXTS)
    depths = files_by_id(folder / "depth", [".png"])
    ids = select(sorted(set(poses) | set(colors) | set(depths)), stride, max_frames)
    both = [i for i in ids if i in colors and i in depths]
    if not both:
        raise InputError(f"{layout} folder {folder} has no frame with both color/<i> and depth/<i>.png files")
    depth_wh, color_wh = probe_size(depths[i] for i in both), probe_size(colors[i] for i in both)
    K = _delivered_K(K_from_4x4(M), k_resolution, color_wh, depth_wh)

    skips, infos, paths = Skips(), [], {}
    for i in ids:
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        reason = _missing(i, colors, depths, poses)
        T = None if reason else read_matrix(poses[i])
        if not reason and not is_valid_pose(T):
            reason = "invalid pose"
        if reason:
            skips.add(reason, str(i))
            continue
        ts = stamps.get(i, synthetic_stamp(i, fps))
        infos.append(FrameInfo(i, ts, K.copy(), T, depth_wh[0], depth_wh[1], name=str(i)))
        paths[str(i)] = (colors[i], depths[i])
    require_frames(infos, layout, folder, skips)
    skips.report(layout, folder, len(infos))

    mesh = find_mesh(folder, mesh_name) if want_mesh else None
    gt = read_gt(folder, mesh) if mesh is not None else None
    metadata = {
        "layout": layout,
        "depth_scale": float(depth_scale),
        "intrinsics": intrinsic_file,
        "timestamps": "scan_info.json" if stamps else f"synthesised from frame ids at {fps:g} Hz",
        "skipped_at_open": skips.count,
    }
    if info_json:
        metadata["exported_from"] = {
            k: info_json.get(k) for k in ("loader", "source", "pose_source", "metadata")
        }
    return folder_scan(
        info_json.get("name", folder.name),
        str(folder),
        infos,
        FolderReader(paths, depth_scale),
        skips,
        mesh=mesh,
        gt=gt,
        metadata=metadata,
        loader=layout,
        pose_source=f"{layout} pose/*.txt",
    )


def _delivered_K(
    K: np.ndarray, k_resolution, color_wh: tuple[int, int], depth_wh: tuple[int, int]
) -> np.ndarray:
    """K scaled per axis from the resolution it refers to (colour, depth or given) to the depth size."""
    if k_resolution is None:
        src_wh = color_wh
    elif k_resolution == "depth":
        src_wh = depth_wh
    else:
        src_wh = k_resolution
        if (src_wh[0] < src_wh[1]) != (color_wh[0] < color_wh[1]):
            raise InputError(
                f"intrinsic_resolution is (W, H); {src_wh} looks swapped for {color_wh[0]}x{color_wh[1]} "
                f"colour images, pass ({src_wh[1]}, {src_wh[0]})"
            )
    return scale_intrinsics(K, src_wh, depth_wh)


def _missing(i: int, colors: dict, depths: dict, poses: dict) -> str:
    for what, table in (("missing colour", colors), ("missing depth", depths), ("missing pose", poses)):
        if i not in table:
            return what
    return ""


def _read_scan_info(folder: Path) -> dict:
    path = folder / SCAN_INFO
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{path} is not valid JSON ({err}); fix or delete it") from None


LOADERS = (
    LoaderSpec(
        "scannet",
        detect_scannet,
        open_scannet,
        "ScanNet SensReader export folder (pose/ color/ depth/ intrinsic/)",
        10,
    ),
    LoaderSpec(
        "openmask3d",
        detect_openmask3d,
        open_openmask3d,
        "OpenMask3D processed scene (pose/ color/ depth/ intrinsic_color.txt)",
        10,
    ),
)
