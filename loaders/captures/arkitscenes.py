"""ARKitScenes raw video folders (`<video_id>/` as the dataset's download script lays them out).

Read: `lowres_wide/<id>_<t>.png` (RGB, 256×192), `lowres_depth/<id>_<t>.png` (uint16 millimetres, LiDAR,
same size), `confidence/<id>_<t>.png` (0 low, 1 medium, 2 high; optional), `lowres_wide_intrinsics/
<id>_<t>.pincam` (one line `w h fx fy cx cy`), and `lowres_wide.traj` (per line `t rx ry rz tx ty tz`: the
world→camera rotation as an axis-angle vector in radians and the translation, `t` in seconds). Frames are
named by their time stamp `t` (3 decimals). A frame's pose is the trajectory sample at its time, or the
interpolation between the samples around it (the trajectory is not sampled at every frame); a frame with no
pose, colour or intrinsics is skipped and counted. `<id>_3dod_mesh.ply` beside them is the mesh.

Converted here: the trajectory is inverted to camera-to-world; the camera axes are OpenCV's already (the
dataset's own tools back-project with a plain pinhole); depth with confidence below `min_confidence`
(default 1; 0 keeps all) is dropped when `confidence/` is present. The world stays as stored.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from loaders.captures.common import (
    OPENCV_CAMERA,
    InputNotes,
    Trajectory,
    check_aspect,
    delivered_K,
    fit_color,
    fit_depth,
    invert_rigid,
    local_path,
    parse_size,
    pose_from_rotvec,
)
from loaders.codec import imread
from loaders.codec import reason as decode_reason
from loaders.scan_folder.common import Skips, find_mesh, select
from loaders.spec import LoaderSpec
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose

log = logging.getLogger("search3d_rec")

TRAJ = "lowres_wide.traj"
_STEM = re.compile(r"^(?P<video>.+)_(?P<t>\d+\.\d+)$")


def detect_arkitscenes(uri: str) -> bool:
    path = local_path(uri)
    if path is None or not path.is_dir():
        return False
    traj = path / TRAJ
    if not (traj.is_file() and (path / "lowres_depth").is_dir() and (path / "lowres_wide").is_dir()):
        return False
    try:
        with traj.open("r", errors="replace") as fh:
            first = fh.readline().split()
        [float(v) for v in first]
    except (OSError, ValueError):
        return False
    return len(first) == 7


def read_traj(path: Path) -> tuple[Trajectory, int]:
    """The trajectory (camera-to-world) and how many lines were not 7 finite numbers."""
    times, poses, bad = [], [], 0
    try:
        text = path.read_text(errors="replace")
    except OSError as err:
        raise InputError(f"cannot read {path} ({err.strerror or err})") from None
    for line in text.splitlines():
        tokens = line.split()
        if not tokens:
            continue
        try:
            values = [float(v) for v in tokens]
        except ValueError:
            values = []
        T = pose_from_rotvec(values[1:4], values[4:7]) if len(values) == 7 else None
        if T is None or not np.isfinite(values[0]) or not is_valid_pose(T):
            bad += 1
            continue
        times.append(values[0])
        poses.append(invert_rigid(T))
    if not poses:
        raise InputError(f"{path} has no readable pose line (expected 't rx ry rz tx ty tz')")
    return Trajectory(np.array(times), poses), bad


def _stems(folder: Path, ext: str) -> dict[str, Path]:
    out = {}
    if folder.is_dir():
        for p in folder.iterdir():
            if p.suffix == ext and _STEM.match(p.stem):
                out[p.stem] = p
    return out


def _pincam(path: Path) -> tuple[tuple[int, int], np.ndarray] | None:
    try:
        values = [float(v) for v in path.read_text().split()]
    except (OSError, ValueError):
        return None
    if len(values) != 6 or not all(np.isfinite(values)) or values[2] <= 0 or values[3] <= 0:
        return None
    w, h, fx, fy, cx, cy = values
    if w < 1 or h < 1:
        return None
    return (int(round(w)), int(round(h))), np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


class ArkitPixels:
    """`read_pixels`: colour, depth and confidence PNGs of one time stamp, fitted to `size`."""

    def __init__(self, paths: dict[str, tuple[Path, Path, Path | None]], size, depth_scale: float,
                 min_confidence: int) -> None:
        self.paths = paths
        self.size = tuple(size)
        self.depth_scale = float(depth_scale)
        self.min_confidence = int(min_confidence)

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        try:
            color_path, depth_path, conf_path = self.paths[info.name]
        except KeyError:
            raise FrameReadError(f"frame {info.name!r} is not part of this folder") from None
        bgr, said = imread(color_path, cv2.IMREAD_COLOR)
        if bgr is None:
            raise FrameReadError(decode_reason(color_path.name, "colour image", said))
        raw, said = imread(depth_path, cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            raise FrameReadError(decode_reason(depth_path.name, "16-bit depth image", said))
        depth = raw.astype(np.float32) * np.float32(1.0 / self.depth_scale)
        if self.min_confidence > 0 and conf_path is not None:
            conf, said = imread(conf_path, cv2.IMREAD_UNCHANGED)
            if conf is None or conf.shape != raw.shape:
                raise FrameReadError(decode_reason(conf_path.name, "confidence image of the depth's size", said))
            depth[conf < self.min_confidence] = 0.0
        return fit_color(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), self.size), fit_depth(depth, self.size)


def open_arkitscenes(
    path: str,
    size: str = "auto",
    min_confidence: int = 1,
    depth_scale: float = 1000.0,
    max_pose_gap: float = 0.25,
    stride: int = 1,
    max_frames: int | None = None,
    load_mesh: bool = True,
) -> Scan:
    """Open an ARKitScenes raw video folder (see module docstring)."""
    import cv2

    folder = Path(path)
    if isinstance(min_confidence, bool) or min_confidence not in (0, 1, 2):
        raise InputError(f"min_confidence must be 0 (keep all depth), 1 or 2, got {min_confidence!r}")
    if not max_pose_gap > 0:
        raise InputError(f"max_pose_gap must be a positive number of seconds, got {max_pose_gap!r}")
    traj, bad_lines = read_traj(folder / TRAJ)
    traj.max_gap_s = float(max_pose_gap)
    depths = _stems(folder / "lowres_depth", ".png")
    colors = _stems(folder / "lowres_wide", ".png")
    intrinsics = _stems(folder / "lowres_wide_intrinsics", ".pincam")
    confs = _stems(folder / "confidence", ".png")
    stems = sorted(set(depths) | set(colors), key=lambda s: float(_STEM.match(s)["t"]))
    if not stems:
        raise InputError(f"{folder}: lowres_depth/ and lowres_wide/ hold no <video>_<time>.png frame")
    first = next((colors[s] for s in stems if s in colors), None)
    probe = imread(first, cv2.IMREAD_UNCHANGED)[0] if first is not None else None
    if probe is None:
        raise InputError(f"{folder}: cannot decode {first}; check the lowres_wide images")
    color_wh = (int(probe.shape[1]), int(probe.shape[0]))
    first_depth = next((depths[s] for s in stems if s in depths), None)
    dprobe = imread(first_depth, cv2.IMREAD_UNCHANGED)[0] if first_depth is not None else None
    depth_wh = color_wh if dprobe is None else (int(dprobe.shape[1]), int(dprobe.shape[0]))
    check_aspect(color_wh, depth_wh, str(folder))
    out_wh = parse_size(size, color_wh, depth_wh)

    skips, infos, paths = Skips(), [], {}
    interpolated = 0
    position = {s: k for k, s in enumerate(stems)}
    for s in select(stems, stride, max_frames):
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        t = float(_STEM.match(s)["t"])
        reason = "missing colour" if s not in colors else "missing depth" if s not in depths else ""
        cam = None
        if not reason:
            pin = _pincam(intrinsics[s]) if s in intrinsics else None
            reason = "missing or unreadable .pincam" if pin is None else ""
            cam = pin
        T = None
        if not reason:
            T, how = traj.at(t)
            reason = "" if T is not None else how
            interpolated += how == "interpolated"
        if reason:
            skips.add(reason, f"{t:.3f}")
            continue
        (pin_wh, K) = cam
        infos.append(FrameInfo(position[s], int(round(t * 1e9)), delivered_K(K, pin_wh, out_wh), T, out_wh[0],
                               out_wh[1], name=s))
        paths[s] = (colors[s], depths[s], confs.get(s))
    said = [skips.summary()] if skips.count else []
    if bad_lines:
        said.append(f"{bad_lines} unreadable line(s) of {TRAJ} left out")
    if not infos:
        raise InputError(f"{folder} has no usable frame: {'; '.join(said) or 'no frame'}")
    if said:
        log.warning("arkitscenes %s: skipped %d of %d frame(s): %s", folder.name, skips.count,
                    skips.count + len(infos), "; ".join(said))

    notes = InputNotes(
        "ARKitScenes raw (lowres_wide, lowres_depth, lowres_wide.traj)",
        frames_in_file=len(stems),
        valid_poses=len(infos),
        color_resolution=color_wh,
        depth_resolution=depth_wh,
        delivered_resolution=out_wh,
        depth_units=f"uint16 ÷ {depth_scale:g} = metres",
        camera_convention=OPENCV_CAMERA + "; trajectory world→camera, axis-angle",
        world="as stored",
        converted=["trajectory inverted to camera-to-world"],
    )
    if interpolated:
        notes.converted.append(f"{interpolated} pose(s) interpolated between trajectory samples")
    notes.resized("colour", color_wh, ", K scaled per axis")
    notes.resized("depth", depth_wh, " (nearest)")
    if confs:
        notes.converted.append(
            f"depth with confidence < {min_confidence} dropped" if min_confidence else "confidence ignored (all depth kept)"
        )
    else:
        notes.lacks.append("confidence maps (all depth used)")
    mesh = find_mesh(folder, f"{folder.name}_3dod_mesh.ply") if load_mesh else None
    if mesh is None:
        notes.lacks.append("mesh (TSDF fusion of the frames)")
    notes.lacks.append("ground truth")
    scan = Scan(
        folder.name,
        str(folder),
        infos,
        ArkitPixels(paths, out_wh, depth_scale, min_confidence),
        mesh=mesh,
        metadata={"input": notes.as_dict(), "depth_scale": float(depth_scale), "min_confidence": int(min_confidence),
                  "skipped_at_open": skips.count},
        loader="arkitscenes",
        pose_source="ARKitScenes lowres_wide.traj",
    )
    scan.skipped_frames.extend(skips.messages())
    return scan


LOADERS = (
    LoaderSpec(
        "arkitscenes",
        detect_arkitscenes,
        open_arkitscenes,
        "ARKitScenes raw video folder (lowres_wide/ lowres_depth/ lowres_wide.traj)",
        20,
    ),
)
