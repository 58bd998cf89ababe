"""COLMAP models written with pycolmap from known poses load with the right metric poses and depth."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from loaders import open_scan
from loaders.colmap import camera_intrinsics, read_colmap_depth
from search3d_rec.errors import InputError

MODEL_SCALE = 0.37  # model units per metre: SfM scale is arbitrary


def _redwood_poses(root: Path) -> list[np.ndarray]:
    lines = (root / "trajectory.log").read_text().split("\n")
    return [np.array([[float(x) for x in lines[5 * k + 1 + r].split()] for r in range(4)]) for k in range(5)]


def _write_model(redwood: Path, out: Path, with_points: bool = True) -> list[np.ndarray]:
    """A COLMAP workspace (sparse/0 + images/) from the Redwood frames, scaled by MODEL_SCALE."""
    import pycolmap

    poses = _redwood_poses(redwood)
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 525.0, 640, 480)
    cam.params = [525.0, 525.0, 320.0, 240.0]  # COLMAP pixel centres: OpenCV's 319.5 + 0.5
    rec.add_camera_with_trivial_rig(cam)
    for i, c2w in enumerate(poses):
        w2c = np.linalg.inv(c2w)
        w2c[:3, 3] *= MODEL_SCALE
        rec.add_image_with_trivial_frame(pycolmap.Image(name=f"{i:05d}.jpg", camera_id=1, image_id=i + 1),
                                         pycolmap.Rigid3d(w2c[:3, :4]))
    if with_points:
        depth = cv2.imread(str(redwood / "depth" / "00000.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        v, u = np.mgrid[0:480:16, 0:640:16]
        z = depth[v, u]
        ok = z > 0
        cam_pts = np.stack([(u[ok] - 319.5) * z[ok] / 525, (v[ok] - 239.5) * z[ok] / 525, z[ok]], axis=1)
        world = cam_pts @ poses[0][:3, :3].T + poses[0][:3, 3]
        for p in world * MODEL_SCALE:
            rec.add_point3D(p, pycolmap.Track(), np.zeros(3, dtype=np.uint8))
    (out / "sparse" / "0").mkdir(parents=True)
    rec.write_binary(str(out / "sparse" / "0"))
    shutil.copytree(redwood / "color", out / "images")
    return poses


def test_user_depth_is_scale_aligned(redwood_dir, tmp_path):
    poses = _write_model(redwood_dir, tmp_path)
    scan = open_scan(str(tmp_path), depth_dir=str(redwood_dir / "depth"))
    assert scan.loader == "colmap" and len(scan) == 5
    assert scan.metadata["scale"] == pytest.approx(1 / MODEL_SCALE, rel=0.01)
    assert scan.metadata["scale_spread"] < 0.05
    for info, ref in zip(scan.infos, poses, strict=True):
        assert np.allclose(info.cam_to_world[:3, :3], ref[:3, :3], atol=1e-6)
        assert np.allclose(info.cam_to_world[:3, 3], ref[:3, 3], atol=0.02)
    assert np.allclose(scan.infos[0].K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    frame = scan[2]
    assert frame.color.shape == (480, 640, 3) and frame.depth.max() == pytest.approx(2.7, abs=0.3)


def test_inconsistent_depth_is_refused(redwood_dir, tmp_path):
    _write_model(redwood_dir, tmp_path)
    wrong = tmp_path / "wrong_depth"
    wrong.mkdir()
    rng = np.random.default_rng(0)
    for i in range(5):  # unrelated depth: per-image ratios disagree
        d = (rng.uniform(0.5, 1.0) * (1000 + 3000 * (i % 2)) * np.ones((480, 640))).astype(np.uint16)
        cv2.imwrite(str(wrong / f"{i:05d}.png"), d)
    with pytest.raises(InputError, match="disagree on scale"):
        open_scan(str(tmp_path), depth_dir=str(wrong))


def test_mvs_depth_maps_in_colmap_format(redwood_dir, tmp_path):
    import pycolmap

    poses = _write_model(redwood_dir, tmp_path, with_points=False)
    maps = tmp_path / "stereo" / "depth_maps"
    maps.mkdir(parents=True)
    metric = []
    for i in range(5):
        d = cv2.imread(str(redwood_dir / "depth" / f"{i:05d}.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000
        metric.append(d)
        pycolmap.DepthMap.from_array(d * MODEL_SCALE, 0.1, 5.0).write(str(maps / f"{i:05d}.jpg.geometric.bin"))
    raw = read_colmap_depth(maps / "00003.jpg.geometric.bin")
    assert raw.shape == (480, 640) and np.allclose(raw, metric[3] * MODEL_SCALE, atol=1e-6)
    scan = open_scan(str(tmp_path), scale=1 / MODEL_SCALE)
    assert scan.metadata["depth"] == "mvs"
    assert np.allclose(scan[3].depth, metric[3], atol=1e-5)
    assert np.allclose(scan.infos[4].cam_to_world[:3, 3], poses[4][:3, 3], atol=1e-6)


def test_no_depth_anywhere_says_what_to_provide(redwood_dir, tmp_path):
    _write_model(redwood_dir, tmp_path)
    with pytest.raises(InputError, match="depth_dir"):
        open_scan(str(tmp_path))


def test_distorted_camera_models_convert_to_opencv():
    import pycolmap

    cam = pycolmap.Camera.create_from_model_name(1, "OPENCV", 500.0, 640, 480)
    cam.params = [500, 510, 320.5, 240.5, -0.1, 0.01, 0.001, -0.002]
    K, D, fisheye = camera_intrinsics(cam)
    assert K[0, 2] == pytest.approx(320.0) and K[1, 1] == pytest.approx(510)
    assert D.tolist() == pytest.approx([-0.1, 0.01, 0.001, -0.002]) and not fisheye
    cam = pycolmap.Camera.create_from_model_name(2, "OPENCV_FISHEYE", 300.0, 640, 480)
    assert camera_intrinsics(cam)[1] is None  # zero coefficients: nothing to undistort
