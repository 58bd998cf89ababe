"""Structure from motion with pycolmap on CPU on synthetic renders, then the COLMAP loader's metric scale.

Slow (about 15 s on two cores): run with `pytest -m slow tests/test_colmap_sfm.py`.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from loaders.kiss_icp import absolute_trajectory_error, align_umeyama
from search3d_rec.cli import colmap_sfm

pytestmark = pytest.mark.slow

FRAMES = 20


def _translation_walk(scene, frames: int) -> list[np.ndarray]:
    """A sideways walk along the room's long axis, on the side away from the furniture, all views facing
    it (translation-dominant, wide baseline; slightly curved so the camera centres are not collinear)."""
    from loaders.synthetic.camera import look_at

    size = np.array(scene.room_size[:2])
    furniture = scene.mesh.vertices[scene.gt.object_instance >= 0].mean(axis=0)
    long_axis = int(np.argmax(size))
    across_axis = 1 - long_axis
    far_side = 0.25 if furniture[across_axis] > size[across_axis] / 2 else 0.75
    s = np.linspace(0.0, 1.0, frames)
    eyes = np.zeros((frames, 3))
    eyes[:, long_axis] = size[long_axis] * (0.3 + 0.4 * s)
    eyes[:, across_axis] = size[across_axis] * far_side + 0.15 * np.sin(np.pi * s)
    eyes[:, 2] = 1.45 + 0.12 * np.cos(np.pi * s)
    forward = furniture - eyes.mean(axis=0)
    forward[2] = 0.0
    forward = forward / np.linalg.norm(forward) + np.array([0.0, 0.0, -0.35])
    return [look_at(eye, eye + forward) for eye in eyes]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    from loaders.synthetic import make_scene

    scene = make_scene("living_room", seed=3, frames=2, width=640, height=480)
    scene.poses = scene.reported_poses = _translation_walk(scene, FRAMES)
    root = tmp_path_factory.mktemp("sfm")
    (root / "images").mkdir()
    (root / "depth").mkdir()
    truth = {}
    for i in range(FRAMES):
        color, depth = scene.render(i)
        name = f"{i:06d}.png"
        cv2.imwrite(str(root / "images" / name), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / name), np.round(depth * 1000).astype(np.uint16))
        truth[name] = scene.poses[i]
    start = time.perf_counter()
    model = colmap_sfm.build_model(root / "images", root, scene.K)
    seconds = time.perf_counter() - start
    (root / "sparse" / "0").mkdir(parents=True)
    model.write_binary(str(root / "sparse" / "0"))
    return root, model, truth, colmap_sfm, seconds


def test_sfm_camera_centres_within_5_cm(workspace):
    root, model, truth, example, seconds = workspace
    assert model.num_reg_images() == FRAMES
    rmse = colmap_sfm.camera_centre_rmse(model, truth)
    print(f"SfM: {FRAMES} images, {model.num_points3D()} points, {seconds:.1f} s, centre RMSE {rmse * 100:.2f} cm")
    assert rmse < 0.02  # about 0.5 cm measured


def test_colmap_loader_recovers_metric_scale(workspace):
    from loaders import open_scan

    root, model, truth, _, _ = workspace
    scan = open_scan(str(root), depth_dir=str(root / "depth"))
    assert scan.loader == "colmap" and len(scan) == FRAMES
    names = [info.name for info in scan.infos]
    estimated = [info.cam_to_world for info in scan.infos]
    reference = [truth[n] for n in names]
    # rigid alignment only: a wrong metric scale shows up as centre error
    ate = absolute_trajectory_error(estimated, reference)
    est = np.array([T[:3, 3] for T in estimated])
    ref = np.array([T[:3, 3] for T in reference])
    _, _, s = align_umeyama(est, ref, with_scale=True)
    print(f"COLMAP loader: scale {scan.metadata['scale']:.4f}, residual scale {s:.4f}, rigid ATE {ate * 100:.2f} cm")
    assert abs(s - 1.0) < 0.02
    assert ate < 0.03
