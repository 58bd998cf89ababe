"""Record3D `.r3d` exports (iPhone/iPad LiDAR or TrueDepth captures), read from the zip in place.

An `.r3d` is a zip archive (recognised by its content: a `metadata` member and `rgbd/` frames, whatever the
file is called). `metadata` is JSON: colour size `w`, `h`; depth size `dw`, `dh`; `K`, the colour camera's
3×3 intrinsics in column-major order; `fps`; `poses`, one `[qx, qy, qz, qw, px, py, pz]` per frame —
ARKit camera-to-world with OpenGL camera axes (x right, y up, looking down −z) in ARKit's y-up world;
optionally `frameTimestamps` (s). Per frame `rgbd/<i>.jpg` (colour), `rgbd/<i>.depth` (LZFSE-compressed
float32 metres at dw×dh) and `rgbd/<i>.conf` (ARKit confidence 0 low, 1 medium, 2 high, uint8, LZFSE).

Converted here: the camera axes to OpenCV's (camera-to-world · diag(1, −1, −1, 1)); depth registered to
colour by scaling (same field of view, lower resolution), both delivered at `size` (default `auto`: the
colour image reduced to at most 640 px on its long side) with K scaled per axis; depth whose confidence is
below `min_confidence` (default 1: ARKit's low-confidence pixels are dropped; 0 keeps everything) set to 0.
The world stays ARKit's (y-up); the run's gravity estimate finds the floor. A frame without a colour or depth
member or a pose is skipped and counted; an unreadable member is skipped when read.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np

from loaders.captures.common import (
    OPENGL_CAMERA,
    InputNotes,
    ZipMembers,
    check_aspect,
    clean_depth,
    decode_color,
    delivered_K,
    fit_color,
    fit_depth,
    jpeg_reduction,
    local_path,
    opengl_to_opencv,
    parse_size,
    pose_from_quaternion,
    zip_names,
)
from loaders.scan_folder.common import Skips, select
from loaders.spec import LoaderSpec
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose

log = logging.getLogger("search3d_rec")

_MEMBER = re.compile(r"^rgbd/(\d+)\.(jpg|jpeg|png|depth|conf)$")


def detect_r3d(uri: str) -> bool:
    """A zip with `metadata` and `rgbd/` members, whatever its name; a file named `.r3d` is claimed too, so
    that a damaged one gets this loader's error."""
    path = local_path(uri)
    if path is None or not path.is_file():
        return False
    names = zip_names(path)
    if names and "metadata" in names and any(n.startswith("rgbd/") for n in names):
        return True
    return path.suffix.lower() == ".r3d"


def _positive_int(meta: dict, key: str, path: Path) -> int:
    value = meta.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= 16384 or value != int(value):
        raise InputError(f"{path}: metadata field {key!r} must be a positive whole number, got {value!r}")
    return int(value)


def read_metadata(members: ZipMembers, path: Path) -> dict:
    try:
        meta = json.loads(members.read("metadata").decode("utf-8"))
    except (FrameReadError, UnicodeDecodeError, ValueError) as err:
        raise InputError(f"{path}: its metadata member is not readable JSON ({err}); the file is damaged") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: its metadata is not a JSON object")
    return meta


def _intrinsics(meta: dict, path: Path) -> np.ndarray:
    try:
        K = np.array(meta["K"], dtype=np.float64).reshape(3, 3).T  # column-major
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{path}: metadata field 'K' must be 9 numbers (column-major 3x3)") from None
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{path}: metadata 'K' has no positive focal length")
    K[2] = (0.0, 0.0, 1.0)
    return K


def _poses(meta: dict, path: Path) -> list[np.ndarray | None]:
    raw = meta.get("poses")
    if not isinstance(raw, list):
        raise InputError(f"{path}: metadata has no 'poses' list")
    out: list[np.ndarray | None] = []
    for p in raw:
        T = None
        if isinstance(p, (list, tuple)) and len(p) == 7:
            try:
                T = pose_from_quaternion([float(v) for v in p[:4]], [float(v) for v in p[4:]])
            except (TypeError, ValueError):
                T = None
        out.append(None if T is None else opengl_to_opencv(T))
    return out


class R3dPixels:
    """`read_pixels` for an `.r3d`: colour, LZFSE depth and confidence members read and fitted to `size`."""

    def __init__(self, members: ZipMembers, color_names: dict[str, str], color_wh, depth_wh, size,
                 min_confidence: int) -> None:
        self.members = members
        self.color_names = color_names
        self.color_wh = tuple(color_wh)
        self.depth_wh = tuple(depth_wh)
        self.size = tuple(size)
        self.min_confidence = int(min_confidence)
        self.reduce = jpeg_reduction(self.color_wh, self.size)

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        import lzfse

        name = self.color_names.get(info.name)
        if name is None:
            raise FrameReadError(f"frame {info.name!r} is not part of {self.members.path.name}")
        color = decode_color(self.members.read(name), name, self.reduce if name.endswith((".jpg", ".jpeg")) else 1)
        dw, dh = self.depth_wh
        raw = self.members.read(f"rgbd/{info.name}.depth")
        try:
            data = lzfse.decompress(raw)
        except lzfse.error as err:
            raise FrameReadError(f"rgbd/{info.name}.depth does not decompress as LZFSE ({err})") from None
        if len(data) != dw * dh * 4:
            raise FrameReadError(f"rgbd/{info.name}.depth holds {len(data)} bytes, expected {dw}x{dh} float32")
        depth = clean_depth(np.frombuffer(data, "<f4").reshape(dh, dw))
        if self.min_confidence > 0 and f"rgbd/{info.name}.conf" in self.members.names:
            conf = self._confidence(info.name)
            depth = np.where(conf >= self.min_confidence, depth, np.float32(0))
        return fit_color(color, self.size), fit_depth(depth, self.size)

    def _confidence(self, name: str) -> np.ndarray:
        import lzfse

        dw, dh = self.depth_wh
        raw = self.members.read(f"rgbd/{name}.conf")
        if len(raw) != dw * dh:  # stored compressed (what Record3D writes); a raw map is taken as is
            try:
                raw = lzfse.decompress(raw)
            except lzfse.error as err:
                raise FrameReadError(f"rgbd/{name}.conf does not decompress as LZFSE ({err})") from None
        if len(raw) != dw * dh:
            raise FrameReadError(f"rgbd/{name}.conf holds {len(raw)} bytes, expected {dw}x{dh}")
        return np.frombuffer(raw, np.uint8).reshape(dh, dw)


def open_r3d(
    path: str,
    size: str = "auto",
    min_confidence: int = 1,
    stride: int = 1,
    max_frames: int | None = None,
) -> Scan:
    """Open a Record3D `.r3d` (see module docstring)."""
    file = Path(path)
    if isinstance(min_confidence, bool) or min_confidence not in (0, 1, 2):
        raise InputError(f"min_confidence must be 0 (keep all depth), 1 or 2, got {min_confidence!r}")
    members = ZipMembers(file)
    meta = read_metadata(members, file)
    color_wh = (_positive_int(meta, "w", file), _positive_int(meta, "h", file))
    depth_wh = (_positive_int(meta, "dw", file), _positive_int(meta, "dh", file))
    check_aspect(color_wh, depth_wh, str(file))
    K = _intrinsics(meta, file)
    poses = _poses(meta, file)
    out_wh = parse_size(size, color_wh, depth_wh)
    K_out = delivered_K(K, color_wh, out_wh)
    fps = meta.get("fps")
    fps = float(fps) if isinstance(fps, (int, float)) and not isinstance(fps, bool) and fps > 0 else 30.0
    stamps = meta.get("frameTimestamps")

    found: dict[int, dict[str, str]] = {}
    for name in members.names:
        m = _MEMBER.match(name)
        if m:
            kind = "color" if m.group(2) in ("jpg", "jpeg", "png") else m.group(2)
            found.setdefault(int(m.group(1)), {})[kind] = name
    ids = sorted(set(found) | set(range(len(poses))))
    skips, infos, color_names = Skips(), [], {}
    for i in select(ids, stride, max_frames):
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        have = found.get(i, {})
        T = poses[i] if i < len(poses) else None
        reason = ("missing colour member" if "color" not in have else
                  "missing depth member" if "depth" not in have else
                  "no pose in metadata" if i >= len(poses) else
                  "invalid pose" if not is_valid_pose(T) else "")
        if reason:
            skips.add(reason, str(i))
            continue
        if isinstance(stamps, list) and len(stamps) == len(poses) and isinstance(stamps[i], (int, float)):
            ts = int(round(float(stamps[i]) * 1e9))
        else:
            ts = int(round(i * 1e9 / fps))
        infos.append(FrameInfo(i, ts, K_out.copy(), T, out_wh[0], out_wh[1], name=str(i)))
        color_names[str(i)] = have["color"]
    if not infos:
        why = skips.summary() if skips.count else "it holds no rgbd/ frame"
        raise InputError(f"{file} has no usable frame: {why}")
    skips.report("r3d", file, len(infos))

    notes = InputNotes(
        "Record3D .r3d",
        frames_in_file=len(ids),
        valid_poses=sum(is_valid_pose(T) for T in poses),
        color_resolution=color_wh,
        depth_resolution=depth_wh,
        delivered_resolution=out_wh,
        depth_units="float32 metres (LZFSE)",
        camera_convention=OPENGL_CAMERA + ", ARKit camera-to-world",
        world="ARKit's, y-up (kept; the run's gravity estimate finds the floor)",
        converted=["camera axes OpenGL → OpenCV (camera-to-world · diag(1, −1, −1, 1))"],
        lacks=["mesh (TSDF fusion of the frames)", "ground truth"],
    )
    notes.resized("colour", color_wh, ", K scaled per axis")
    notes.resized("depth", depth_wh, " (nearest; registered to colour by scaling)")
    notes.converted.append(
        f"depth with ARKit confidence < {min_confidence} dropped" if min_confidence else "confidence ignored (all depth kept)"
    )
    scan = Scan(
        file.stem,
        str(file),
        infos,
        R3dPixels(members, color_names, color_wh, depth_wh, out_wh, min_confidence),
        metadata={"input": notes.as_dict(), "fps": fps, "min_confidence": int(min_confidence),
                  "skipped_at_open": skips.count},
        loader="r3d",
        pose_source="r3d metadata poses (ARKit)",
    )
    scan.skipped_frames.extend(skips.messages())
    return scan


LOADERS = (LoaderSpec("r3d", detect_r3d, open_r3d, "Record3D .r3d export (zip with metadata and rgbd/)", 20),)
