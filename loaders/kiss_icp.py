"""Camera poses for unposed RGB-D sequences with KISS-ICP (point-to-point ICP odometry on depth).

`estimate_poses(scan)` back-projects each frame's depth (pixel stride 2), registers it with KISS-ICP
using indoor depth-camera settings, and returns the same scan with `cam_to_world` filled in, expressed
in the first frame's world (or a given initial pose). Settings measured to work indoors (see the
project's research notes): deskew off (depth cameras have no per-point times), max_range 6 m (4 m, the
usual advice, clips the far walls of a living room and left too few structural points on our synthetic
rooms: 30–60 cm drift against 1 cm at 6 m), voxel 0.04 m — set explicitly, because KISS-ICP derives it from max_range only inside `load_config` — and a
lower adaptive threshold (initial 0.3 m, min motion 0.02 m) instead of the LiDAR defaults.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import Scan

log = logging.getLogger("search3d_rec")


@dataclass(frozen=True)
class KissIcpSettings:
    max_range: float = 6.0
    min_range: float = 0.2
    voxel_size: float = 0.04
    initial_threshold: float = 0.3
    min_motion_th: float = 0.02
    max_points_per_voxel: int = 20
    stride: int = 2


def backproject(depth: np.ndarray, K: np.ndarray, stride: int = 2) -> np.ndarray:
    """(N, 3) float64 points in the camera frame from the valid pixels of a depth image."""
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    z = depth[v, u].astype(np.float64)
    valid = np.isfinite(z) & (z > 0)
    z, u, v = z[valid], u[valid], v[valid]
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def _make_odometry(settings: KissIcpSettings):
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    config = load_config(None)
    config.data.deskew = False
    config.data.max_range = settings.max_range
    config.data.min_range = settings.min_range
    config.mapping.voxel_size = settings.voxel_size  # not derived from max_range after load_config
    config.mapping.max_points_per_voxel = settings.max_points_per_voxel
    config.adaptive_threshold.initial_threshold = settings.initial_threshold
    config.adaptive_threshold.min_motion_th = settings.min_motion_th
    return KissICP(config)


def estimate_poses(
    scan: Scan,
    settings: KissIcpSettings | None = None,
    initial_pose: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Scan:
    """The scan with KISS-ICP poses; frames with too few depth points are skipped and counted."""
    settings = settings or KissIcpSettings()
    if len(scan) == 0:
        raise InputError(f"{scan.source}: no frames to estimate poses from")
    if initial_pose is None:
        first = scan.infos[0].cam_to_world
        initial_pose = np.eye(4) if first is None else np.asarray(first, dtype=np.float64)
    odometry = _make_odometry(settings)
    infos, skipped = [], []
    for position, info in enumerate(scan.infos):
        try:
            frame = scan[position]
        except FrameReadError as err:
            skipped.append(str(err))
            continue
        points = backproject(frame.depth, frame.K, settings.stride)
        points = points[np.linalg.norm(points, axis=1) < settings.max_range]
        if len(points) < 100:
            skipped.append(f"{info.name or info.index}: under 100 valid depth points")
            continue
        odometry.register_frame(points, np.array([]))
        infos.append(replace(info, cam_to_world=initial_pose @ np.asarray(odometry.last_pose, dtype=np.float64)))
        if progress is not None:
            progress(position + 1, len(scan))
    if skipped:
        log.warning("KISS-ICP skipped %d frame(s): %s", len(skipped), "; ".join(skipped[:10]))
    if not infos:
        raise InputError(f"{scan.source}: no frame has enough valid depth for KISS-ICP")
    posed = scan.with_infos(infos, pose_source="kiss-icp")
    posed.metadata = {**scan.metadata, "kiss_icp": settings.__dict__ | {"skipped": len(skipped)}}
    return posed


def align_umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = False):
    """(R, t, s) minimising ‖s·R·source + t − target‖ over point pairs (Umeyama 1991)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    xs, xt = source - mu_s, target - mu_t
    cov = xt.T @ xs / len(source)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / xs.var(axis=0).sum()) if with_scale else 1.0
    t = mu_t - s * R @ mu_s
    return R, t, s


def absolute_trajectory_error(estimated: np.ndarray, reference: np.ndarray, with_scale: bool = False) -> float:
    """ATE: RMSE (m) of camera centres after the best rigid (or similarity) alignment."""
    est = np.asarray([T[:3, 3] for T in estimated])
    ref = np.asarray([T[:3, 3] for T in reference])
    R, t, s = align_umeyama(est, ref, with_scale)
    residual = (s * (R @ est.T)).T + t - ref
    return float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
