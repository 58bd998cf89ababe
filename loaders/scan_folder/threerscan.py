"""3RScan sequences: `frame-%06d.color.jpg / .depth.pgm / .pose.txt` with `_info.txt`.

The path may be the scan folder (holding `sequence/` and `mesh.refined.v2.obj`) or the sequence folder
itself. Detector rule: `_info.txt` in the folder or in its `sequence/`, next to `frame-*.pose.txt` files.

Poses are 4×4 camera-to-world in metres. Colour (960×540) and depth (224×172) are registered and differ
only in size, so colour is resized to the depth size and the depth intrinsics
(`m_calibrationDepthIntrinsic`, 4×4 row-major) are used; depth raw / `m_depthShift` (1000) → metres.
3RScan stores no timestamps: they are synthesised from frame ids at `fps`.
"""

from __future__ import annotations

import re
from pathlib import Path

from loaders.scan_folder.common import (
    DEFAULT_FPS,
    FolderReader,
    K_from_4x4,
    Skips,
    as_dir,
    folder_scan,
    probe_size,
    read_key_values,
    read_matrix,
    read_mesh,
    require_frames,
    select,
    synthetic_stamp,
)
from loaders.spec import LoaderSpec
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose, scale_intrinsics

_FRAME = re.compile(r"^frame-(\d+)\.(color|depth|pose)\.(\w+)$")
MESH_NAME = "mesh.refined.v2.obj"


def _sequence_dir(d: Path) -> Path | None:
    for cand in (d, d / "sequence"):
        if (cand / "_info.txt").is_file():
            return cand
    return None


def detect_3rscan(uri: str) -> bool:
    d = as_dir(uri)
    seq = _sequence_dir(d) if d else None
    return bool(seq and next(seq.glob("frame-*.pose.txt"), None) is not None)


def _index_files(seq: Path) -> dict[str, dict[int, Path]]:
    """{"color"|"depth"|"pose": {frame id: path}} from one directory listing."""
    out: dict[str, dict[int, Path]] = {"color": {}, "depth": {}, "pose": {}}
    for path in seq.iterdir():
        m = _FRAME.match(path.name)
        if m:
            out[m.group(2)].setdefault(int(m.group(1)), path)
    return out


def _depth_intrinsics(info: dict[str, str], seq: Path) -> tuple:
    """(K, (W, H)) of the depth camera from `_info.txt`."""
    try:
        M = [float(x) for x in info["m_calibrationDepthIntrinsic"].split()]
        wh = (int(info["m_depthWidth"]), int(info["m_depthHeight"]))
    except (KeyError, ValueError):
        raise InputError(
            f"{seq / '_info.txt'} lacks m_calibrationDepthIntrinsic / m_depthWidth / m_depthHeight"
        ) from None
    if len(M) != 16:
        raise InputError(f"{seq / '_info.txt'}: m_calibrationDepthIntrinsic must have 16 numbers")
    return K_from_4x4([M[0:4], M[4:8], M[8:12], M[12:16]]), wh


def open_3rscan(
    path: str,
    depth_scale: float | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float = DEFAULT_FPS,
    load_mesh: bool = True,
) -> Scan:
    """Open a 3RScan sequence; `depth_scale` defaults to `m_depthShift` from `_info.txt`."""
    root = Path(path)
    seq = _sequence_dir(root)
    if seq is None:
        raise InputError(f"{root} has no _info.txt (nor sequence/_info.txt); unzip sequence.zip first")
    info = read_key_values(seq / "_info.txt")
    scale = float(depth_scale if depth_scale is not None else info.get("m_depthShift", 1000))
    K_depth, info_wh = _depth_intrinsics(info, seq)
    files = _index_files(seq)
    ids = select(sorted(set().union(*files.values())), stride, max_frames)
    probe = next((i for i in ids if i in files["depth"]), None)
    if probe is None:
        raise InputError(f"3rscan folder {seq} has no frame-XXXXXX.depth.pgm file")
    depth_wh = probe_size(files["depth"][i] for i in ids if i in files["depth"])
    K = scale_intrinsics(K_depth, info_wh, depth_wh)

    skips, infos, paths = Skips(), [], {}
    for i in ids:
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        missing = [k for k in ("color", "depth", "pose") if i not in files[k]]
        T = None if missing else read_matrix(files["pose"][i])
        if missing or not is_valid_pose(T):
            skips.add(f"missing {missing[0]}" if missing else "invalid pose", f"{i:06d}")
            continue
        name = f"{i:06d}"
        infos.append(FrameInfo(i, synthetic_stamp(i, fps), K.copy(), T, depth_wh[0], depth_wh[1], name=name))
        paths[name] = (files["color"][i], files["depth"][i])
    require_frames(infos, "3rscan", seq, skips)
    skips.report("3rscan", seq, len(infos))

    scan_dir = seq.parent if seq.name == "sequence" else seq
    mesh_path = scan_dir / MESH_NAME
    mesh = read_mesh(mesh_path) if load_mesh and mesh_path.is_file() else None
    metadata = {
        "layout": "3rscan",
        "sensor": info.get("m_sensorName", ""),
        "depth_scale": scale,
        "color_size": [int(info.get("m_colorWidth", 0)), int(info.get("m_colorHeight", 0))],
        "timestamps": f"synthesised from frame ids at {fps:g} Hz",
        "skipped_at_open": skips.count,
    }
    return folder_scan(
        scan_dir.name,
        str(root),
        infos,
        FolderReader(paths, scale),
        skips,
        mesh=mesh,
        metadata=metadata,
        loader="3rscan",
        pose_source="3rscan frame-*.pose.txt",
    )


LOADERS = (
    LoaderSpec(
        "3rscan",
        detect_3rscan,
        open_3rscan,
        "3RScan scan or sequence/ folder (frame-XXXXXX.color.jpg, _info.txt)",
        10,
    ),
)
