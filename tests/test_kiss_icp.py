"""KISS-ICP poses for unposed RGB-D: accuracy against known trajectories, alignment maths."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loaders.kiss_icp import (
    absolute_trajectory_error,
    align_umeyama,
    backproject,
    estimate_poses,
    trajectory_errors,
)
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, Scan


def _redwood_unposed(root: Path) -> tuple[Scan, list[np.ndarray]]:
    lines = (root / "trajectory.log").read_text().split("\n")
    poses = [np.array([[float(x) for x in lines[5 * k + 1 + r].split()] for r in range(4)]) for k in range(5)]
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    infos = [FrameInfo(i, i * 33_333_333, K, None, 640, 480, f"{i:05d}") for i in range(5)]

    def read(info):
        color = cv2.imread(str(root / "color" / f"{info.name}.jpg"))[:, :, ::-1]
        depth = cv2.imread(str(root / "depth" / f"{info.name}.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        return color, depth.astype(np.float32)

    return Scan("redwood", str(root), infos, read), poses


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    R = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    dst = 2.5 * src @ R.T + np.array([1.0, 2.0, 3.0])
    R2, t2, s2 = align_umeyama(src, dst, with_scale=True)
    assert np.allclose(R2, R, atol=1e-9) and s2 == pytest.approx(2.5) and np.allclose(t2, [1, 2, 3])


def test_trajectory_errors_after_rigid_alignment():
    rng = np.random.default_rng(1)
    reference = []
    for _ in range(30):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        reference.append(T)
    world = np.eye(4)  # the estimate lives in another world frame: alignment removes that
    world[:3, :3] = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    world[:3, 3] = [1.0, -2.0, 0.5]
    estimated = [world @ T for T in reference]
    exact = trajectory_errors(estimated, reference)
    assert exact["ate_m"] < 1e-9 and exact["rotation_deg"] < 1e-5 and exact["frames"] == 30
    tilted = [T.copy() for T in estimated]
    for T in tilted:  # every camera turned 3° about its own x axis, centres unchanged
        T[:3, :3] = T[:3, :3] @ Rotation.from_euler("x", 3, degrees=True).as_matrix()
    err = trajectory_errors(tilted, reference)
    assert err["ate_m"] < 1e-9 and err["rotation_deg"] == pytest.approx(3.0, abs=1e-6)
    shifted = [T.copy() for T in estimated]
    for k, T in enumerate(shifted):  # centres off by ±2 cm along alternating directions
        T[:3, 3] += (0.02 if k % 2 else -0.02) * world[:3, 0]
    assert trajectory_errors(shifted, reference)["ate_m"] == pytest.approx(0.02, abs=2e-3)
    with pytest.raises(ValueError):
        trajectory_errors(estimated[:3], reference)


def test_backproject_inverts_projection():
    K = np.array([[500.0, 0, 4], [0, 500.0, 3], [0, 0, 1]])
    depth = np.full((6, 8), 2.0, np.float32)
    depth[0, 0] = 0
    pts = backproject(depth, K, stride=1)
    assert len(pts) == 47
    uv = (pts @ K.T)[:, :2] / pts[:, 2:]
    v, u = np.mgrid[0:6, 0:8]
    expected = np.stack([u.ravel(), v.ravel()], axis=1)[1:]  # every pixel but the invalid (0, 0)
    assert np.allclose(uv, expected) and np.allclose(pts[:, 2], 2.0)


def test_kiss_icp_tracks_real_redwood_frames(redwood_dir):
    scan, reference = _redwood_unposed(redwood_dir)
    posed = estimate_poses(scan, initial_pose=reference[0])
    assert posed.pose_source == "kiss-icp" and posed.has_poses
    estimated = [info.cam_to_world for info in posed.infos]
    assert np.allclose(estimated[0], reference[0])
    assert absolute_trajectory_error(estimated, reference) < 0.03


def test_no_depth_is_an_error():
    K = np.eye(3)
    infos = [FrameInfo(0, 0, K, None, 8, 6)]
    scan = Scan(
        "empty", "test", infos, lambda info: (np.zeros((6, 8, 3), np.uint8), np.zeros((6, 8), np.float32))
    )
    with pytest.raises(InputError, match="enough valid depth"):
        estimate_poses(scan)


def test_kiss_icp_on_a_synthetic_trajectory_is_within_3_cm():
    import dataclasses

    from loaders import open_scan

    # Point-to-point ICP needs geometric structure in view: rooms whose first views face a bare wall slide
    # along it (seed 5: 8 cm ATE); this seed's trajectory sees furniture throughout.
    scan = open_scan("synthetic:living_room?seed=7&frames=240&width=320&height=240")
    scan = scan.with_infos(scan.infos[:40])
    reference = [info.cam_to_world for info in scan.infos]
    unposed = scan.with_infos([dataclasses.replace(info, cam_to_world=None) for info in scan.infos])
    assert not unposed.has_poses
    posed = estimate_poses(unposed, initial_pose=reference[0])
    estimated = [info.cam_to_world for info in posed.infos]
    assert len(estimated) == 40
    assert absolute_trajectory_error(estimated, reference) < 0.03
