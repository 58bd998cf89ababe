"""COLMAP reconstructions (pycolmap 4.x) as posed RGB-D scans, aligned to metric scale.

Input: a sparse model folder (cameras/images/points3D .bin or .txt, rigs/frames when present) or a
workspace holding one (`sparse/`, `sparse/0`, `dense/sparse`), plus its images. Poses come from
`cam_from_world()` (world → camera; inverted). Intrinsics come from each camera model, with COLMAP's
pixel-centre convention converted to OpenCV's (cx − 0.5, cy − 0.5); images of distorted models are
undistorted to the model's pinhole K.

Depth, in this order: COLMAP MVS depth maps (`stereo/depth_maps/<image>.geometric.bin`, else
`.photometric.bin`), or a user depth folder (`depth_dir=`) matched by image name. SfM models have an
arbitrary scale: with metric user depth, the scale is the median ratio between the depth images and the
depths of the sparse points seen in each image; its spread is reported, and a spread above
`max_scale_spread` is refused. MVS depth is in model units; pass `scale=` to make it metric.
Geometry: `meshed-*.ply` when present, else the pipeline's TSDF fusion.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from loaders.codec import imread
from loaders.codec import reason as decode_reason
from loaders.spec import LoaderSpec
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Mesh, Scan

log = logging.getLogger("search3d_rec")

_MODEL_FILES = ("cameras.bin", "cameras.txt")
_IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".JPG", ".JPEG", ".PNG")


def find_model_dir(root: Path) -> Path | None:
    """The sparse model folder inside a workspace (or the folder itself)."""
    for candidate in (
        root,
        root / "sparse",
        root / "sparse" / "0",
        root / "dense" / "sparse",
        root / "dense" / "0" / "sparse",
    ):
        if any((candidate / f).exists() for f in _MODEL_FILES):
            return candidate
    sparse = root / "sparse"
    if sparse.is_dir():
        for sub in sorted(sparse.iterdir()):
            if any((sub / f).exists() for f in _MODEL_FILES):
                return sub
    return None


def _detect(uri: str) -> bool:
    path = Path(uri)
    return path.is_dir() and find_model_dir(path) is not None


def read_colmap_depth(path: str | Path) -> np.ndarray:
    """A COLMAP MVS depth map (`W&H&C&` header, then float32 channel planes, each row-major)."""
    raw = Path(path).read_bytes()
    fields, pos = [], 0
    for _ in range(3):
        end = raw.index(b"&", pos)
        fields.append(int(raw[pos:end]))
        pos = end + 1
    width, height, channels = fields
    data = np.frombuffer(raw, dtype="<f4", offset=pos, count=width * height * channels)
    planes = data.reshape(channels, height, width)
    return np.ascontiguousarray(planes[0] if channels == 1 else planes.transpose(1, 2, 0))


def camera_intrinsics(camera) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """(K in OpenCV pixel convention, OpenCV distortion coefficients or None, fisheye?) of a camera."""
    name = camera.model.name
    p = np.asarray(camera.params, dtype=np.float64)
    if name in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        extra = p[3:]
    elif name in ("PINHOLE", "OPENCV", "FULL_OPENCV", "OPENCV_FISHEYE"):
        fx, fy, cx, cy = p[:4]
        extra = p[4:]
    else:
        raise InputError(
            f"COLMAP camera model {name} is not supported; undistort the images first "
            "(colmap image_undistorter) and load the dense workspace"
        )
    K = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]])
    if name in ("SIMPLE_PINHOLE", "PINHOLE") or not np.any(extra):
        return K, None, False
    if name == "SIMPLE_RADIAL":
        return K, np.array([extra[0], 0, 0, 0]), False
    if name == "RADIAL":
        return K, np.array([extra[0], extra[1], 0, 0]), False
    if name in ("OPENCV", "FULL_OPENCV"):
        return K, extra.copy(), False
    if name == "SIMPLE_RADIAL_FISHEYE":
        return K, np.array([extra[0], 0, 0, 0]), True
    if name == "RADIAL_FISHEYE":
        return K, np.array([extra[0], extra[1], 0, 0]), True
    return K, extra[:4].copy(), True  # OPENCV_FISHEYE


def _undistort_maps(K: np.ndarray, D: np.ndarray, fisheye: bool, size: tuple[int, int]):
    import cv2

    if fisheye:
        return cv2.fisheye.initUndistortRectifyMap(K, D, np.eye(3), K, size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(K, D, None, K, size, cv2.CV_32FC1)


def _find_image_dir(root: Path, model_dir: Path, image_dir: str | None) -> Path:
    if image_dir:
        return Path(image_dir)
    for candidate in (
        model_dir.parent / "images",
        model_dir.parent.parent / "images",
        root / "images",
        root / "dense" / "images",
    ):
        if candidate.is_dir():
            return candidate
    raise InputError(f"{root}: no images/ folder next to the COLMAP model; pass --opt image_dir=PATH")


def _depth_source(root: Path, model_dir: Path, depth_dir: str | None):
    """('mvs', folder) or ('user', folder) or raise when there is no depth anywhere."""
    if depth_dir:
        return "user", Path(depth_dir)
    for base in (model_dir.parent, model_dir.parent.parent, root, root / "dense"):
        folder = base / "stereo" / "depth_maps"
        if folder.is_dir() and any(folder.glob("*.bin")):
            return "mvs", folder
    raise InputError(
        f"{root}: the COLMAP model has no depth; run COLMAP's dense reconstruction (stereo/depth_maps/"
        "*.geometric.bin) or pass a metric depth folder with --opt depth_dir=PATH (depth images named like the colour images)"
    )


def _user_depth_file(folder: Path, image_name: str) -> Path | None:
    stem = Path(image_name).stem
    for ext in (".png", ".npy", ".tiff", ".tif", ".exr"):
        candidate = folder / (stem + ext)
        if candidate.exists():
            return candidate
    return None


def _read_user_depth(path: Path, depth_scale: float) -> np.ndarray:
    import cv2

    if path.suffix == ".npy":
        depth = np.load(path).astype(np.float32)
    else:
        raw, said = imread(path, cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise FrameReadError(decode_reason(path.name, "depth image", said))
        depth = raw.astype(np.float32) / (depth_scale if raw.dtype == np.uint16 else 1.0)
    depth[~np.isfinite(depth)] = 0
    return depth


def estimate_scale(
    points_world: np.ndarray,
    poses_w2c: list[np.ndarray],
    Ks: list[np.ndarray],
    depths: list[np.ndarray],
    max_points: int = 4000,
    seed: int = 0,
) -> tuple[float, float, int]:
    """(median metric/model ratio, relative spread of per-image medians, samples) from sparse points.

    Each image's sparse points are projected with its model pose; the ratio of the depth image's value at
    the pixel to the point's model depth is collected. Occlusions give outliers, hence medians.
    """
    rng = np.random.default_rng(seed)
    per_image = []
    total = 0
    for T, K, depth in zip(poses_w2c, Ks, depths, strict=True):
        pts = points_world
        if len(pts) > max_points:
            pts = pts[rng.choice(len(pts), max_points, replace=False)]
        cam = pts @ T[:3, :3].T + T[:3, 3]
        z = cam[:, 2]
        front = z > 1e-6
        uv = cam[front] @ K.T
        u = np.round(uv[:, 0] / uv[:, 2]).astype(int)
        v = np.round(uv[:, 1] / uv[:, 2]).astype(int)
        h, w = depth.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = depth[v[inside], u[inside]]
        ok = d > 0
        ratios = d[ok] / z[front][inside][ok]
        if len(ratios) >= 10:
            per_image.append(float(np.median(ratios)))
            total += len(ratios)
    if not per_image:
        raise InputError(
            "cannot align the COLMAP model to the depth: no sparse point projects onto valid depth"
        )
    medians = np.asarray(per_image)
    scale = float(np.median(medians))
    q75, q25 = np.percentile(medians, [75, 25])
    return scale, float((q75 - q25) / scale), total


def open_colmap(
    uri: str,
    image_dir: str | None = None,
    depth_dir: str | None = None,
    depth_scale: float = 1000.0,
    scale: float | None = None,
    max_scale_spread: float = 0.1,
    **_options,
) -> Scan:
    """Open a COLMAP reconstruction; see the module docstring for the depth and scale rules."""
    import cv2
    import pycolmap

    root = Path(uri)
    model_dir = find_model_dir(root)
    if model_dir is None:
        raise InputError(f"{root}: no COLMAP model (cameras.bin/.txt) found")
    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except Exception as err:  # pycolmap raises plain RuntimeError/ValueError on bad files
        raise InputError(f"{model_dir}: cannot read the COLMAP model ({_short(err)})") from None
    images_folder = _find_image_dir(root, model_dir, image_dir)
    depth_kind, depth_folder = _depth_source(root, model_dir, depth_dir)

    entries, skipped = [], []
    for image_id in sorted(rec.images):
        im = rec.images[image_id]
        if not im.has_pose:
            skipped.append(f"{im.name}: not registered")
            continue
        color_path = images_folder / im.name
        if depth_kind == "mvs":
            depth_path = next(
                (
                    p
                    for p in (
                        depth_folder / f"{im.name}.geometric.bin",
                        depth_folder / f"{im.name}.photometric.bin",
                    )
                    if p.exists()
                ),
                None,
            )
        else:
            depth_path = _user_depth_file(depth_folder, im.name)
        if not color_path.exists() or depth_path is None:
            skipped.append(f"{im.name}: missing {'colour' if not color_path.exists() else 'depth'}")
            continue
        cw = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        w2c = np.vstack([np.asarray(cw.matrix(), dtype=np.float64), [0, 0, 0, 1]])
        camera = rec.cameras[im.camera_id]
        K, D, fisheye = camera_intrinsics(camera)
        entries.append(
            (im.name, color_path, depth_path, w2c, K, D, fisheye, int(camera.width), int(camera.height))
        )
    if skipped:
        log.warning("COLMAP: skipped %d image(s): %s", len(skipped), "; ".join(skipped[:10]))
    if not entries:
        raise InputError(f"{root}: no registered image has both a colour image and depth")

    read_depth = (
        (lambda p: read_colmap_depth(p))
        if depth_kind == "mvs"
        else (lambda p: _read_user_depth(p, depth_scale))
    )
    spread, samples = 0.0, 0
    if scale is None:
        if depth_kind == "user":
            points = np.asarray([p.xyz for p in rec.points3D.values()], dtype=np.float64)
            if len(points) == 0:
                raise InputError(
                    f"{model_dir}: the model has no 3D points to align the depth scale; pass --opt scale=S"
                )
            step = max(1, len(entries) // 20)  # 20 images are plenty for a median
            sample = entries[::step]
            scale, spread, samples = estimate_scale(
                points, [e[3] for e in sample], [e[4] for e in sample], [read_depth(e[2]) for e in sample]
            )
            if spread > max_scale_spread:
                raise InputError(
                    f"{root}: depth and COLMAP model disagree on scale (median {scale:.4f}, spread {spread:.1%} > "
                    f"{max_scale_spread:.0%}); check that depth_dir matches these images, or pass --opt scale=S"
                )
        else:
            scale = 1.0
            log.warning("COLMAP MVS depth is in model units; pass --opt scale=S to make the scene metric")

    maps_cache: dict = {}
    infos = []
    for i, (name, _c, _d, w2c, K, _D, _f, width, height) in enumerate(entries):
        c2w = np.linalg.inv(w2c)
        c2w[:3, 3] *= scale
        infos.append(FrameInfo(i, int(i * 1e9 / 30), K, c2w, width, height, name))
    lookup = {e[0]: e for e in entries}

    def read_pixels(info: FrameInfo):
        _name, color_path, depth_path, _w2c, K, D, fisheye, width, height = lookup[info.name]
        color, said = imread(color_path, cv2.IMREAD_COLOR)
        if color is None:
            raise FrameReadError(decode_reason(color_path.name, "image", said))
        color = cv2.cvtColor(color, cv2.COLOR_BGR2RGB)
        depth = read_depth(depth_path) * (scale if depth_kind == "mvs" else 1.0)
        if color.shape[:2] != (height, width):
            color = cv2.resize(color, (width, height), interpolation=cv2.INTER_AREA)
        if depth.shape[:2] != (height, width):
            depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
        if D is not None:
            key = (K.tobytes(), D.tobytes(), width, height)  # one map per distinct camera
            if key not in maps_cache:
                maps_cache[key] = _undistort_maps(K, D, fisheye, (width, height))
            m1, m2 = maps_cache[key]
            color = cv2.remap(color, m1, m2, cv2.INTER_LINEAR)
            depth = cv2.remap(depth, m1, m2, cv2.INTER_NEAREST)
        return color, depth

    mesh = _load_mesh(root, model_dir, scale)
    return Scan(
        root.name,
        str(root),
        infos,
        read_pixels,
        mesh=mesh,
        metadata={
            "colmap_model": str(model_dir),
            "depth": depth_kind,
            "scale": scale,
            "scale_spread": spread,
            "scale_samples": samples,
            "skipped": len(skipped),
        },
        loader="colmap",
        pose_source="colmap",
    )


def _load_mesh(root: Path, model_dir: Path, scale: float) -> Mesh | None:
    import open3d as o3d

    for base in (model_dir.parent, model_dir.parent.parent, root, root / "dense"):
        for path in sorted(base.glob("meshed-*.ply")):
            m = o3d.io.read_triangle_mesh(str(path))
            if len(m.triangles) == 0:
                continue
            colors = (np.asarray(m.vertex_colors) * 255).astype(np.uint8) if m.has_vertex_colors() else None
            return Mesh(np.asarray(m.vertices) * scale, np.asarray(m.triangles), colors)
    return None


def _short(err: Exception) -> str:
    return " ".join(str(err).split())[:200]


LOADERS = (
    LoaderSpec(
        "colmap",
        _detect,
        open_colmap,
        "a COLMAP model or workspace (cameras/images/points3D) + images + depth",
        5,
    ),
)
