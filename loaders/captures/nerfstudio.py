"""nerfstudio datasets with depth: a `transforms.json` (or the folder holding it), as nerfstudio's
`ns-process-data`, Polycam, Record3D and ScanNet++ exports write it.

Read: per frame `file_path` (colour image, relative to the JSON's folder), `transform_matrix` (4×4 or 3×4
camera-to-world with OpenGL camera axes: x right, y up, looking down −z) and `depth_file_path` (a 16-bit
PNG, a float image or a `.npy`; values × `depth_unit_scale_factor` = metres, nerfstudio's default 1e-3 for
millimetres). Intrinsics `fl_x fl_y cx cy w h` at the top level or per frame (a frame's own win), or
`camera_angle_x`; `camera_model` OPENCV with `k1 k2 k3 p1 p2` is undistorted to its pinhole K (fisheye
models are refused). A frame whose image, depth or pose is missing is skipped and counted.

Converted here: the camera axes to OpenCV's (camera-to-world · diag(1, −1, −1, 1)); colour and depth
delivered at `size` (default `auto`) with K scaled per axis. The world (nerfstudio often rotates COLMAP's
to z-up) stays as stored; the run's gravity estimate finds the floor. There is no time stamp: frames are
stamped at `fps` in file order.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from loaders.captures.common import (
    OPENGL_CAMERA,
    InputNotes,
    clean_depth,
    delivered_K,
    fit_color,
    fit_depth,
    head,
    local_path,
    opengl_to_opencv,
    parse_size,
)
from loaders.codec import imread
from loaders.codec import reason as decode_reason
from loaders.scan_folder.common import DEFAULT_FPS, Skips, select, synthetic_stamp
from loaders.spec import LoaderSpec
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose

log = logging.getLogger("search3d_rec")

TRANSFORMS = "transforms.json"
_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x")
_DISTORTION = ("k1", "k2", "p1", "p2", "k3")


def transforms_path(path: Path) -> Path | None:
    if path.is_dir():
        path = path / TRANSFORMS
    return path if path.is_file() else None


def detect_nerfstudio(uri: str) -> bool:
    """A JSON object with a `frames` list of `transform_matrix` entries (judged by content, not name)."""
    path = local_path(uri)
    file = transforms_path(path) if path is not None else None
    if file is None:
        return False
    start = head(file, 65536).lstrip()
    return start.startswith(b"{") and b'"frames"' in start and b'"transform_matrix"' in start


def _number(value) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _camera(meta: dict, frame: dict) -> dict:
    """The frame's intrinsics and distortion: its own keys over the top-level ones."""
    cam = {k: meta[k] for k in (*_INTRINSIC_KEYS, *_DISTORTION, "camera_model") if k in meta}
    cam.update({k: frame[k] for k in (*_INTRINSIC_KEYS, *_DISTORTION, "camera_model") if k in frame})
    return cam


def _resolve(root: Path, name) -> Path | None:
    if not isinstance(name, str) or not name:
        return None
    path = root / name
    if path.is_file():
        return path
    for ext in (".png", ".jpg", ".jpeg"):  # Blender-style paths without an extension
        if (root / (name + ext)).is_file():
            return root / (name + ext)
    return None


def _pose(frame: dict) -> np.ndarray | None:
    try:
        M = np.array(frame["transform_matrix"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        return None
    if M.shape == (3, 4):
        M = np.vstack([M, [0.0, 0.0, 0.0, 1.0]])
    if M.shape != (4, 4) or not is_valid_pose(M):
        return None
    return opengl_to_opencv(M)


class NerfstudioPixels:
    """`read_pixels`: colour and depth files of a frame, undistorted when the camera is, fitted to `size`."""

    def __init__(self, paths: dict[str, tuple[Path, Path]], size, depth_factor: float, maps: dict) -> None:
        self.paths = paths
        self.size = tuple(size)
        self.depth_factor = float(depth_factor)
        self.maps = maps

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        try:
            color_path, depth_path = self.paths[info.name]
        except KeyError:
            raise FrameReadError(f"frame {info.name!r} is not part of this dataset") from None
        bgr, said = imread(color_path, cv2.IMREAD_COLOR)
        if bgr is None:
            raise FrameReadError(decode_reason(color_path.name, "colour image", said))
        depth = self._depth(depth_path)
        color = fit_color(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), self.size)
        depth = fit_depth(depth, self.size)
        maps = self.maps.get(info.name)
        if maps is not None:
            color = cv2.remap(color, maps[0], maps[1], cv2.INTER_LINEAR)
            depth = cv2.remap(depth, maps[0], maps[1], cv2.INTER_NEAREST)
        return color, depth

    def _depth(self, path: Path) -> np.ndarray:
        import cv2

        if path.suffix.lower() == ".npy":
            try:
                raw = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as err:
                raise FrameReadError(f"cannot read depth {path.name} ({err})") from None
            raw = np.squeeze(raw)
        else:
            raw, said = imread(path, cv2.IMREAD_UNCHANGED)
            if raw is None:
                raise FrameReadError(decode_reason(path.name, "depth image", said))
        if raw.ndim != 2 or raw.dtype == np.uint8 or not np.issubdtype(raw.dtype, np.number):
            raise FrameReadError(f"depth {path.name} must be one channel of 16-bit or float values")
        return clean_depth(raw.astype(np.float32) * np.float32(self.depth_factor))


def _pinhole(cam: dict, probe_wh) -> tuple[np.ndarray, tuple[int, int]] | None:
    w = _number(cam.get("w")) or (probe_wh[0] if probe_wh else None)
    h = _number(cam.get("h")) or (probe_wh[1] if probe_wh else None)
    if not w or not h:
        return None
    fx = _number(cam.get("fl_x"))
    if fx is None and _number(cam.get("camera_angle_x")):
        fx = 0.5 * w / math.tan(0.5 * float(cam["camera_angle_x"]))
    fy = _number(cam.get("fl_y")) or fx
    cx = _number(cam.get("cx"))
    cy = _number(cam.get("cy"))
    cx = w / 2.0 if cx is None else cx
    cy = h / 2.0 if cy is None else cy
    if not fx or not fy or fx <= 0 or fy <= 0:
        return None
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), (int(round(w)), int(round(h)))


def open_nerfstudio(
    path: str,
    size: str = "auto",
    depth_unit_scale_factor: float = 1e-3,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float = DEFAULT_FPS,
) -> Scan:
    """Open a nerfstudio `transforms.json` with depth (see module docstring)."""
    import cv2

    file = transforms_path(Path(path))
    if file is None:
        raise InputError(f"{path} has no {TRANSFORMS}")
    if not depth_unit_scale_factor > 0:
        raise InputError(f"depth_unit_scale_factor must be positive, got {depth_unit_scale_factor!r}")
    try:
        meta = json.loads(file.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{file} is not readable JSON ({err})") from None
    frames = meta.get("frames") if isinstance(meta, dict) else None
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{file} has no 'frames' list")
    if not any(isinstance(f, dict) and "depth_file_path" in f for f in frames):
        raise InputError(
            f"{file} has no depth_file_path: search3d-rec needs depth with each image "
            "(nerfstudio data without depth cannot be fused into a mesh)"
        )
    model = str(meta.get("camera_model", "OPENCV")).upper()
    if "FISHEYE" in model or model == "EQUIRECTANGULAR":
        raise InputError(f"{file}: camera_model {model} is not a pinhole camera; undistort the images first")
    root = file.parent

    skips, infos, paths, maps = Skips(), [], {}, {}
    color_wh = depth_wh = out_wh = None
    probe_wh = None
    undistorted = 0
    for k in select(list(range(len(frames))), stride, max_frames):
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        frame = frames[k] if isinstance(frames[k], dict) else {}
        color_path = _resolve(root, frame.get("file_path"))
        depth_path = _resolve(root, frame.get("depth_file_path"))
        T = _pose(frame)
        cam = _camera(meta, frame)
        if color_path is not None and probe_wh is None and not (_number(cam.get("w")) and _number(cam.get("h"))):
            img = imread(color_path, cv2.IMREAD_UNCHANGED)[0]
            probe_wh = None if img is None else (int(img.shape[1]), int(img.shape[0]))
        pin = _pinhole(cam, probe_wh)
        reason = ("missing image" if color_path is None else "missing depth" if depth_path is None else
                  "invalid transform_matrix" if T is None else "no intrinsics" if pin is None else "")
        if reason:
            skips.add(reason, str(k))
            continue
        K, wh = pin
        if color_wh is None:
            color_wh = wh
            d = imread(depth_path, cv2.IMREAD_UNCHANGED)[0] if depth_path.suffix.lower() != ".npy" else None
            if d is None and depth_path.suffix.lower() == ".npy":
                try:
                    d = np.squeeze(np.load(depth_path, mmap_mode="r", allow_pickle=False))
                except (OSError, ValueError):
                    d = None
            depth_wh = wh if d is None or d.ndim != 2 else (int(d.shape[1]), int(d.shape[0]))
            out_wh = parse_size(size, color_wh, depth_wh)
        K_out = delivered_K(K, wh, out_wh)
        dist = np.array([_number(cam.get(key)) or 0.0 for key in ("k1", "k2", "p1", "p2", "k3")])
        if np.any(dist != 0):
            maps[str(k)] = cv2.initUndistortRectifyMap(K_out, dist, None, K_out, out_wh, cv2.CV_32FC1)
            undistorted += 1
        infos.append(FrameInfo(k, synthetic_stamp(k, fps), K_out, T, out_wh[0], out_wh[1], name=str(k)))
        paths[str(k)] = (color_path, depth_path)
    if not infos:
        raise InputError(f"{file} has no usable frame: {skips.summary() or 'no frame'}")
    skips.report("nerfstudio", file.parent, len(infos))

    notes = InputNotes(
        f"nerfstudio transforms.json ({model})",
        frames_in_file=len(frames),
        valid_poses=sum(isinstance(f, dict) and _pose(f) is not None for f in frames),
        color_resolution=color_wh,
        depth_resolution=depth_wh,
        delivered_resolution=out_wh,
        depth_units=f"value × {depth_unit_scale_factor:g} = metres",
        camera_convention=OPENGL_CAMERA + ", transform_matrix camera-to-world",
        world="as stored (nerfstudio's own orientation; the run's gravity estimate finds the floor)",
        converted=["camera axes OpenGL → OpenCV (camera-to-world · diag(1, −1, −1, 1))"],
        lacks=["mesh (TSDF fusion of the frames)", "ground truth", f"time stamps (synthesised at {fps:g} Hz)"],
    )
    if undistorted:
        notes.converted.append(f"{undistorted} frame(s) undistorted to the pinhole K")
    notes.resized("colour", color_wh, ", K scaled per axis")
    notes.resized("depth", depth_wh, " (nearest)")
    scan = Scan(
        root.name,
        str(file),
        infos,
        NerfstudioPixels(paths, out_wh, depth_unit_scale_factor, maps),
        metadata={"input": notes.as_dict(), "depth_unit_scale_factor": float(depth_unit_scale_factor),
                  "skipped_at_open": skips.count},
        loader="nerfstudio",
        pose_source="transforms.json transform_matrix",
    )
    scan.skipped_frames.extend(skips.messages())
    return scan


LOADERS = (
    LoaderSpec(
        "nerfstudio",
        detect_nerfstudio,
        open_nerfstudio,
        "nerfstudio transforms.json with depth_file_path (or its folder)",
        20,
    ),
)
