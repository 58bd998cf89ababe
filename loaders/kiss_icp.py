"""Camera poses for unposed RGB-D sequences with KISS-ICP (point-to-point ICP odometry on depth).

`estimate_poses(scan)` back-projects each frame's depth (pixel stride 2), registers it with KISS-ICP
using indoor depth-camera settings, and returns the same scan with `cam_to_world` filled in, expressed
in the first frame's world (or a given initial pose). Settings measured to work indoors (see the
project's research notes): deskew off (depth cameras have no per-point times), max_range 6 m (4 m, the
usual advice, clips the far walls of a living room and left too few structural points on our synthetic
rooms: 30–60 cm drift against 1 cm at 6 m), voxel 0.04 m — set explicitly, because KISS-ICP derives it from max_range only inside `load_config` — and a
lower adaptive threshold (initial 0.3 m, min motion 0.02 m) instead of the LiDAR defaults.

Scans with a LiDAR are posed from it instead when `estimate_poses` is given a `LidarSource` (the sweeps
and the LiDAR → camera mount; an MCAP log provides one, `loaders.robotlog.lidar.scan_lidar`): KISS-ICP runs
on the sweeps with `LIDAR_SETTINGS` (max range 25 m, voxel 0.1 m set explicitly, deskew only when the
cloud has per-point times), and each camera pose is the LiDAR pose interpolated at the camera stamp
(lerp + slerp, never extrapolated) composed with the LiDAR → camera transform. This module reads no
file format itself.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from loaders.tf_tree import TfBuffer, TfLookupError
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan

log = logging.getLogger("search3d_rec")

LIDAR_POSE_SOURCE = "kiss-icp lidar"
ODOMETRY_FRAME = "kiss_icp_odom"  # the world of LiDAR-odometry poses: the first registered sweep's frame

Sweep = tuple[int, np.ndarray, np.ndarray | None]  # (stamp ns, (N, 3) points in the LiDAR frame, times)


class LidarSource(Protocol):
    """What LiDAR odometry needs from a recording: its sweeps and the LiDAR's mount on the camera."""

    @property
    def name(self) -> str:
        """The sensor's name in messages and in the pose source (an MCAP log: the topic)."""

    @property
    def frame_id(self) -> str:
        """The LiDAR's frame ('' when the recording names none)."""

    @property
    def count(self) -> int:
        """How many sweeps the recording holds."""

    def sweeps(self, bad: Counter) -> Iterable[Sweep]:
        """The sweeps in time order; unreadable ones are counted in `bad` by reason and left out."""

    def lidar_to_camera(self, stamp: int) -> np.ndarray:
        """T_lidar_camera at `stamp` (4×4); raises TfLookupError when the mount is unknown then."""


@dataclass(frozen=True)
class KissIcpSettings:
    max_range: float = 6.0
    min_range: float = 0.2
    voxel_size: float = 0.04
    initial_threshold: float = 0.3
    min_motion_th: float = 0.02
    max_points_per_voxel: int = 20
    stride: int = 2
    deskew: bool = False  # used only when the points carry per-point times (LiDAR)
    max_num_threads: int = 0  # 0: all cores


# LiDAR: longer range, coarser voxels (set explicitly: KISS-ICP derives them only in load_config), an
# adaptive threshold a little looser than depth's (a spinning LiDAR sees the whole room at once), one
# thread.
LIDAR_SETTINGS = KissIcpSettings(
    max_range=25.0,
    min_range=0.3,
    voxel_size=0.1,
    initial_threshold=0.5,
    min_motion_th=0.02,
    stride=1,
    # bit-identical runs (parallel sums vary in order); KISS-ICP fixes its TBB thread limit process-wide
    # at its first instance, so this holds when that instance is a LiDAR one. Sweeps are small.
    max_num_threads=1,
)


def backproject(depth: np.ndarray, K: np.ndarray, stride: int = 2) -> np.ndarray:
    """(N, 3) float64 points in the camera frame from the valid pixels of a depth image."""
    v, u = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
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
    config.data.deskew = settings.deskew
    config.data.max_range = settings.max_range
    config.data.min_range = settings.min_range
    config.mapping.voxel_size = settings.voxel_size  # not derived from max_range after load_config
    config.mapping.max_points_per_voxel = settings.max_points_per_voxel
    config.adaptive_threshold.initial_threshold = settings.initial_threshold
    config.adaptive_threshold.min_motion_th = settings.min_motion_th
    config.registration.max_num_threads = settings.max_num_threads
    return KissICP(config)


def estimate_poses(
    scan: Scan,
    settings: KissIcpSettings | None = None,
    initial_pose: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
    lidar_settings: KissIcpSettings | None = None,
    lidar: LidarSource | None = None,
) -> Scan:
    """The scan with KISS-ICP poses; frames with too few depth points are skipped and counted.

    With a `lidar` source (`loaders.robotlog.lidar.scan_lidar` gives one for MCAP logs with a PointCloud2
    topic) the poses come from LiDAR odometry (`lidar_poses`), else from the depth images. Either way the
    first frame keeps its input pose when it has one (else `initial_pose`, else identity / the first
    LiDAR sweep's frame). A scan its loader already posed from its LiDAR is returned as it is."""
    if len(scan) == 0:
        raise InputError(f"{scan.source}: no frames to estimate poses from")
    if initial_pose is None and scan.pose_source.startswith(LIDAR_POSE_SOURCE):
        return scan  # the loader already posed it from the LiDAR
    if lidar is not None:
        posed = lidar_poses(scan, lidar, lidar_settings, initial_pose)
        return posed if initial_pose is not None else _keep_first_pose(scan, posed)
    settings = settings or KissIcpSettings()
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
        infos.append(
            replace(info, cam_to_world=initial_pose @ np.asarray(odometry.last_pose, dtype=np.float64))
        )
        if progress is not None:
            progress(position + 1, len(scan))
    if skipped:
        log.warning("KISS-ICP skipped %d frame(s): %s", len(skipped), "; ".join(skipped[:10]))
    if not infos:
        raise InputError(f"{scan.source}: no frame has enough valid depth for KISS-ICP")
    posed = scan.with_infos(infos, pose_source="kiss-icp")
    posed.metadata = {**scan.metadata, "kiss_icp": settings.__dict__ | {"skipped": len(skipped)}}
    return posed


def _keep_first_pose(original: Scan, posed: Scan) -> Scan:
    """`posed` moved rigidly so that its first frame has the pose it had in `original` (if it had one)."""
    before = {info.index: info.cam_to_world for info in original.infos}.get(posed.infos[0].index)
    if before is None:
        return posed
    anchor = np.asarray(before, dtype=np.float64) @ np.linalg.inv(posed.infos[0].cam_to_world)
    return posed.with_infos([replace(i, cam_to_world=anchor @ i.cam_to_world) for i in posed.infos])


def lidar_odometry(
    scans: Iterable[tuple[int, np.ndarray, np.ndarray | None]],
    settings: KissIcpSettings = LIDAR_SETTINGS,
) -> tuple[list[int], list[np.ndarray], list[str]]:
    """KISS-ICP over (stamp, (N, 3) points in the LiDAR frame, per-point times or None) scans in time
    order: (stamps, LiDAR poses in the first registered scan's frame, reasons for skipped scans)."""
    odometry = _make_odometry(settings)
    stamps: list[int] = []
    poses: list[np.ndarray] = []
    skipped: list[str] = []
    for stamp, points, times in scans:
        norms = np.linalg.norm(points, axis=1)
        keep = (norms > settings.min_range) & (norms < settings.max_range)
        if keep.sum() < 100:
            skipped.append(f"{stamp}: under 100 points in range")
            continue
        use_times = settings.deskew and times is not None and np.ptp(times[keep]) > 0
        if use_times:
            t = times[keep]
            t = (t - t.min()) / np.ptp(t)  # normalised to [0, 1] over the sweep
        odometry.register_frame(points[keep].astype(np.float64), t if use_times else np.array([]))
        stamps.append(int(stamp))
        poses.append(np.asarray(odometry.last_pose, dtype=np.float64).copy())
    return stamps, poses, skipped


def lidar_camera_poses(
    lidar: LidarSource, infos: list[FrameInfo], settings: KissIcpSettings = LIDAR_SETTINGS
) -> tuple[list[FrameInfo], dict[str, int]]:
    """`infos` with cam_to_world = LiDAR odometry pose at the frame stamp (interpolated, never
    extrapolated) ∘ T_lidar_camera, and the counts of frames left out (by reason)."""
    bad: Counter = Counter()
    stamps, poses, skipped_scans = lidar_odometry(lidar.sweeps(bad), settings)
    dropped = sum(bad.values()) + len(skipped_scans)
    if dropped:
        reasons = [*(f"{n} {why}" for why, n in bad.items()), *skipped_scans[:5]]
        log.warning(
            "%s: LiDAR odometry skipped %d of %d scan(s): %s",
            lidar.name,
            dropped,
            lidar.count,
            "; ".join(reasons),
        )
    if not stamps:
        raise InputError(f"{lidar.name}: no LiDAR scan could be registered; check the PointCloud2 messages")
    odometry = TfBuffer()
    frame = lidar.frame_id or ODOMETRY_FRAME + "_lidar"
    for stamp, T in zip(stamps, poses, strict=True):
        odometry.add_matrix(ODOMETRY_FRAME, frame, stamp, T)
    out, skipped = [], Counter()
    for info in infos:
        try:
            T_odom_lidar = odometry.lookup(ODOMETRY_FRAME, frame, info.timestamp)
        except TfLookupError:
            skipped["outside the LiDAR odometry's time range"] += 1
            continue
        try:
            T_lidar_camera = lidar.lidar_to_camera(info.timestamp)
        except TfLookupError:
            skipped["no TF from the LiDAR to the camera"] += 1
            continue
        out.append(replace(info, cam_to_world=T_odom_lidar @ T_lidar_camera))
    if not out:
        raise InputError(
            f"LiDAR odometry on {lidar.name} covers none of the {len(infos)} frames "
            f"({', '.join(f'{n} {why}' for why, n in skipped.items())}; scans {stamps[0] / 1e9:.3f}–"
            f"{stamps[-1] / 1e9:.3f} s); check the LiDAR stamps and its TF"
        )
    return out, dict(skipped)


def lidar_poses(
    scan: Scan,
    lidar: LidarSource,
    settings: KissIcpSettings | None = None,
    initial_pose: np.ndarray | None = None,
) -> Scan:
    """`scan` with camera poses from KISS-ICP LiDAR odometry on `lidar`'s sweeps: in the first sweep's
    frame, or left-multiplied by `initial_pose`. Frames outside the LiDAR's time range are skipped and
    counted."""
    infos, skipped = lidar_camera_poses(lidar, scan.infos, settings or LIDAR_SETTINGS)
    if skipped:
        log.warning(
            "%s: LiDAR poses for %d of %d frame(s); left out: %s",
            scan.name,
            len(infos),
            len(scan.infos),
            ", ".join(f"{n} {why}" for why, n in skipped.items()),
        )
    if initial_pose is not None:
        infos = [replace(i, cam_to_world=np.asarray(initial_pose) @ i.cam_to_world) for i in infos]
    posed = scan.with_infos(infos, pose_source=f"{LIDAR_POSE_SOURCE} ({lidar.name})")
    posed.metadata = {**scan.metadata, "lidar_topic": lidar.name, "lidar_frame": lidar.frame_id}
    posed.metadata["skipped"] = {**scan.metadata.get("skipped", {}), **skipped}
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


def absolute_trajectory_error(
    estimated: np.ndarray, reference: np.ndarray, with_scale: bool = False
) -> float:
    """ATE: RMSE (m) of camera centres after the best rigid (or similarity) alignment."""
    est = np.asarray([T[:3, 3] for T in estimated])
    ref = np.asarray([T[:3, 3] for T in reference])
    R, t, s = align_umeyama(est, ref, with_scale)
    residual = (s * (R @ est.T)).T + t - ref
    return float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def trajectory_errors(estimated: list[np.ndarray], reference: list[np.ndarray]) -> dict[str, float]:
    """Pose error of an estimated trajectory against the true one, after the best rigid alignment of the
    camera centres (Umeyama): translation RMSE (ATE, m) and rotation RMSE (degrees, the angle of
    R_refᵀ·R_align·R_est per frame)."""
    est, ref = np.asarray(estimated, np.float64), np.asarray(reference, np.float64)
    if est.shape != ref.shape or len(est) == 0:
        raise ValueError("trajectories must have the same, non-zero number of poses")
    R, t, _ = align_umeyama(est[:, :3, 3], ref[:, :3, 3])
    residual = est[:, :3, 3] @ R.T + t - ref[:, :3, 3]
    relative = np.einsum("nji,jk,nkl->nil", ref[:, :3, :3], R, est[:, :3, :3])  # R_refᵀ · R · R_est
    cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angles = np.degrees(np.arccos(cos))
    return {
        "ate_m": float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))),
        "rotation_deg": float(np.sqrt(np.mean(angles**2))),
        "frames": len(est),
    }
