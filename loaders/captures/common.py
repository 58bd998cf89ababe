"""What the capture formats share: camera conventions, the delivered frame size, content sniffing, and the
`input` description that `inspect` prints.

Conventions (DESIGN.md): every loader here delivers `cam_to_world` in the OpenCV camera frame (x right,
y down, z forward) and colour and depth at one resolution with K scaled per axis. The input's world frame is
kept as it is (ARKit's is y-up, ScanNet's and ARKitScenes' z-up): gravity is estimated afterwards, never
assumed. Each loader lists what it converted in `Scan.metadata["input"]`.
"""

from __future__ import annotations

import logging
import re
import threading
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import scale_intrinsics

log = logging.getLogger("search3d_rec")

OPENCV_CAMERA = "OpenCV camera (x right, y down, z forward)"
OPENGL_CAMERA = "OpenGL camera (x right, y up, z backward)"
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])  # right-multiplied: flips the camera's y and z axes
AUTO_MAX_SIDE = 640  # `size=auto`: the colour image reduced to at most this many pixels on its long side
ZIP_MAGIC = b"PK\x03\x04"
EBML_MAGIC = b"\x1a\x45\xdf\xa3"  # Matroska / WebM


# ---------------------------------------------------------------------------------------------- poses


def opengl_to_opencv(cam_to_world: np.ndarray) -> np.ndarray:
    """An OpenGL/ARKit camera-to-world pose (camera looks down −z, y up) as an OpenCV camera's pose."""
    return np.asarray(cam_to_world, dtype=np.float64) @ OPENGL_TO_OPENCV


def pose_from_quaternion(q_xyzw, t) -> np.ndarray | None:
    """4×4 from a quaternion (x, y, z, w; normalised here) and a translation; None when not finite/zero."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q_xyzw, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if q.shape != (4,) or t.shape != (3,) or not (np.isfinite(q).all() and np.isfinite(t).all()):
        return None
    if np.linalg.norm(q) < 1e-9:
        return None
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = t
    return T


def pose_from_rotvec(rotvec, t) -> np.ndarray | None:
    """4×4 from an axis-angle vector (radians) and a translation; None when not finite."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(rotvec, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if r.shape != (3,) or t.shape != (3,) or not (np.isfinite(r).all() and np.isfinite(t).all()):
        return None
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(r).as_matrix()
    T[:3, 3] = t
    return T


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """The inverse of a rigid 4×4 transform (exact transpose of the rotation)."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


# ---------------------------------------------------------------------------------------------- sizes


def parse_size(size, color_wh: tuple[int, int], depth_wh: tuple[int, int], what: str = "size") -> tuple[int, int]:
    """The delivered (W, H): `"auto"` (colour reduced to ≤ 640 px on its long side, never below depth),
    `"color"`, `"depth"`, or an explicit `"WxH"` / (W, H)."""
    if isinstance(size, str) and size.strip().lower() in ("auto", "color", "colour", "depth"):
        key = size.strip().lower()
        if key == "depth":
            return tuple(depth_wh)
        if key in ("color", "colour"):
            return tuple(color_wh)
        long_side = max(color_wh)
        if long_side <= AUTO_MAX_SIDE or long_side <= max(depth_wh):
            return tuple(color_wh)
        scale = max(AUTO_MAX_SIDE, max(depth_wh)) / long_side
        return int(round(color_wh[0] * scale)), int(round(color_wh[1] * scale))
    try:
        parts = re.split(r"[,x\s]+", size.strip("()[] ")) if isinstance(size, str) else list(size)
        w, h = (int(float(p)) for p in parts)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{what} must be auto, color, depth or WxH (e.g. 640x480), got {size!r}") from None
    if w < 8 or h < 8 or w > 16384 or h > 16384:
        raise InputError(f"{what} {w}x{h} is out of range; use 8..16384 pixels per side")
    return w, h


def check_aspect(color_wh: tuple[int, int], depth_wh: tuple[int, int], what: str) -> None:
    """Colour and depth must cover the same field of view (same aspect ratio within 1 %) to be resized
    onto each other; a portrait/landscape mix or a cropped depth map cannot be registered by scaling."""
    a = color_wh[0] / color_wh[1]
    b = depth_wh[0] / depth_wh[1]
    if abs(a - b) > 0.01 * max(a, b):
        raise InputError(
            f"{what}: colour {color_wh[0]}x{color_wh[1]} and depth {depth_wh[0]}x{depth_wh[1]} have "
            "different aspect ratios, so depth cannot be registered to colour by scaling"
        )


def fit_color(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """RGB resized to `size` (area interpolation down, linear up)."""
    import cv2

    if (rgb.shape[1], rgb.shape[0]) == tuple(size):
        return rgb
    shrink = rgb.shape[1] > size[0]
    return cv2.resize(rgb, tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def fit_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Depth resized to `size` with nearest neighbours (never mixes a foreground and a background depth)."""
    import cv2

    if (depth.shape[1], depth.shape[0]) == tuple(size):
        return depth
    return cv2.resize(depth, tuple(size), interpolation=cv2.INTER_NEAREST)


def delivered_K(K: np.ndarray, src_wh: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    return scale_intrinsics(K, tuple(src_wh), tuple(size))


def clean_depth(depth: np.ndarray) -> np.ndarray:
    """float32 metres with 0 wherever the value is not a positive finite number."""
    depth = np.asarray(depth, dtype=np.float32)
    bad = ~np.isfinite(depth) | (depth <= 0)
    if bad.any():
        depth = np.where(bad, np.float32(0), depth)
    return depth


def decode_color(data: bytes, what: str, reduce: int = 1) -> np.ndarray:
    """JPEG/PNG bytes → RGB uint8; `reduce` 2/4/8 decodes a JPEG at that fraction (DCT scaling)."""
    import cv2

    from loaders.codec import imdecode, reason

    flags = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}.get(
        reduce, cv2.IMREAD_COLOR
    )
    img, said = imdecode(data, flags)
    if img is None:
        raise FrameReadError(reason(what, "colour image", said))
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def jpeg_reduction(color_wh: tuple[int, int], size: tuple[int, int]) -> int:
    """The largest JPEG decode reduction (1, 2, 4, 8) that still gives at least `size` pixels."""
    k = 1
    while k < 8 and color_wh[0] // (2 * k) >= size[0] and color_wh[1] // (2 * k) >= size[1]:
        k *= 2
    return k


# ---------------------------------------------------------------------------------------------- sniffing


def head(path: str | Path, n: int = 64) -> bytes:
    """The first `n` bytes of a regular file (b"" for anything else)."""
    p = Path(path)
    try:
        if not p.is_file():
            return b""
        with p.open("rb") as fh:
            return fh.read(n)
    except OSError:
        return b""


def zip_names(path: str | Path) -> set[str] | None:
    """Member names of a zip file (judged by its magic bytes, not its extension); None otherwise."""
    if head(path, 4) != ZIP_MAGIC:
        return None
    try:
        with zipfile.ZipFile(path) as z:
            return set(z.namelist())
    except (zipfile.BadZipFile, OSError, ValueError):
        return None


def local_path(uri: str) -> Path | None:
    """The existing local path a URI names, or None (URIs with a scheme are not files)."""
    if "://" in uri:
        return None
    p = Path(uri)
    return p if p.exists() else None


# ---------------------------------------------------------------------------------------------- zip access


class ZipMembers:
    """A zip archive kept open for reading members on demand (one lock: frames may be read from the
    pipeline's worker thread while the main thread reads others)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        try:
            self._zip = zipfile.ZipFile(path)
            self.names = set(self._zip.namelist())
        except (zipfile.BadZipFile, OSError, ValueError) as err:
            raise InputError(f"{path} is not a readable zip archive ({err}); the file may be damaged") from None

    def __del__(self) -> None:
        z = getattr(self, "_zip", None)
        if z is not None:
            z.close()

    def read(self, name: str) -> bytes:
        with self._lock:
            try:
                return self._zip.read(name)
            except KeyError:
                raise FrameReadError(f"{self.path.name} has no member {name}") from None
            except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:  # CRC, truncation, bad data
                raise FrameReadError(f"cannot read {name} from {self.path.name} ({err})") from None


# ---------------------------------------------------------------------------------------------- description


@dataclass
class InputNotes:
    """What a capture holds and what the loader converted: `Scan.metadata["input"]`, shown by `inspect`."""

    format: str
    frames_in_file: int = 0
    valid_poses: int = 0
    color_resolution: tuple[int, int] | None = None
    depth_resolution: tuple[int, int] | None = None
    delivered_resolution: tuple[int, int] | None = None
    depth_units: str = ""
    camera_convention: str = OPENCV_CAMERA
    world: str = "as in the input (gravity is estimated by the run)"
    converted: list[str] = field(default_factory=list)
    lacks: list[str] = field(default_factory=list)

    def resized(self, what: str, src: tuple[int, int] | None, K_src: str) -> None:
        """Record a resize of `what` from `src` to the delivered size."""
        if src is not None and self.delivered_resolution is not None and tuple(src) != tuple(self.delivered_resolution):
            dw, dh = self.delivered_resolution
            self.converted.append(f"{what} {src[0]}x{src[1]} → {dw}x{dh}{K_src}")

    def as_dict(self) -> dict:
        def wh(v):
            return None if v is None else [int(v[0]), int(v[1])]

        return {
            "format": self.format,
            "frames_in_file": int(self.frames_in_file),
            "valid_poses": int(self.valid_poses),
            "color_resolution": wh(self.color_resolution),
            "depth_resolution": wh(self.depth_resolution),
            "delivered_resolution": wh(self.delivered_resolution),
            "depth_units": self.depth_units,
            "camera_convention": self.camera_convention,
            "world": self.world,
            "converted": list(self.converted),
            "lacks": list(self.lacks),
        }


# ---------------------------------------------------------------------------------------------- trajectories


class Trajectory:
    """Camera-to-world poses sampled at times (s); `at(t)` is the pose at a frame's time: the sample within
    `exact_s`, else the interpolation (slerp, linear position) between the two samples around it when they
    are at most `max_gap_s` apart, else None (the frame is not posed)."""

    def __init__(self, times: np.ndarray, poses: list[np.ndarray], exact_s: float = 1e-3,
                 max_gap_s: float = 0.25) -> None:
        order = np.argsort(times, kind="stable")
        self.times = np.asarray(times, dtype=np.float64)[order]
        self.poses = [poses[i] for i in order]
        self.exact_s = exact_s
        self.max_gap_s = max_gap_s

    def __len__(self) -> int:
        return len(self.poses)

    def at(self, t: float) -> tuple[np.ndarray | None, str]:
        """(pose, how): how is "sample", "interpolated" or why there is none."""
        from scipy.spatial.transform import Rotation, Slerp

        if not len(self.poses):
            return None, "no trajectory"
        k = int(np.searchsorted(self.times, t))
        near = [j for j in (k - 1, k) if 0 <= j < len(self.times)]
        best = min(near, key=lambda j: abs(self.times[j] - t))
        if abs(self.times[best] - t) <= self.exact_s:
            return self.poses[best], "sample"
        if k == 0 or k == len(self.times):
            return None, "outside the trajectory's time span"
        t0, t1 = self.times[k - 1], self.times[k]
        if t1 - t0 > self.max_gap_s:
            return None, f"no pose within {self.max_gap_s:g} s"
        a, b = self.poses[k - 1], self.poses[k]
        w = (t - t0) / (t1 - t0)
        R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))([w]).as_matrix()[0]
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = (1 - w) * a[:3, 3] + w * b[:3, 3]
        return T, "interpolated"
