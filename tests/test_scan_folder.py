"""Scan-folder loaders: each layout written by the test in its exact form, plus the real Redwood frames."""

import logging
import shutil

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loaders import find_loader, open_scan
from loaders.scan_folder.tum import TUM_INTRINSICS, associate
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import scale_intrinsics


def _pose(i: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1 * i, -0.05 * i, 0.2]).as_matrix()
    T[:3, 3] = [0.1 * i, 0.2, 1.0 - 0.05 * i]
    return T


def _color(w: int, h: int, i: int) -> np.ndarray:
    """A smooth RGB pattern that differs per frame (survives JPEG and resizing well)."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 255 // w, y * 255 // h, np.full_like(x, 40 * i % 256)], -1).astype(np.uint8)


def _write_rgb(path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _write_depth(path, raw: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), raw.astype(np.uint16))


def _write_matrix(path, M: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, M, fmt="%.17g")


def _ascii_ply(path, vertices: np.ndarray, colors: np.ndarray, faces: np.ndarray) -> None:
    head = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x", "property float y",
            "property float z", "property uchar red", "property uchar green", "property uchar blue",
            f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    rows = [f"{v[0]} {v[1]} {v[2]} {c[0]} {c[1]} {c[2]}" for v, c in zip(vertices, colors, strict=True)]
    rows += [f"3 {f[0]} {f[1]} {f[2]}" for f in faces]
    path.write_text("\n".join(head + rows) + "\n")


K_COLOR = np.array([[100.0, 0, 48], [0, 90, 32], [0, 0, 1]])  # for the 96×64 colour images below
MESH_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], dtype=np.float32)[::-1].copy()
MESH_C = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [9, 8, 7]], dtype=np.uint8)
MESH_F = np.array([[0, 1, 2], [1, 3, 2]])


def _scannet_layout(root, ids=(0, 5, 10, 15, 20), openmask3d=False):
    """Colour 96×64, depth 64×48 (different aspect: per-axis scaling), frame 10 -inf pose, 15 no depth."""
    for i in ids:
        _write_rgb(root / "color" / (f"{i}.png" if openmask3d else f"{i}.jpg"), _color(96, 64, i))
        if i != 15:
            _write_depth(root / "depth" / f"{i}.png", np.full((48, 64), 1000 + i))
        _write_matrix(root / "pose" / f"{i}.txt", np.full((4, 4), -np.inf) if i == 10 else _pose(i))
    M = np.eye(4)
    M[:3, :3] = K_COLOR
    _write_matrix(root / "intrinsic" / "intrinsic_color.txt", M)
    if not openmask3d:
        _write_matrix(root / "intrinsic" / "intrinsic_depth.txt", M)
    mesh_name = f"{root.name}.ply" if openmask3d else f"{root.name}_vh_clean_2.ply"
    _ascii_ply(root / mesh_name, MESH_V, MESH_C, MESH_F)
    return root


def test_scannet_layout_pairs_by_id_and_skips(tmp_path, caplog):
    root = _scannet_layout(tmp_path / "scene0000_00")
    assert find_loader(str(root)).name == "scannet"
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_scan(str(root))
    assert [i.index for i in scan.infos] == [0, 5, 20]
    assert [i.name for i in scan.infos] == ["0", "5", "20"]
    assert len(scan.skipped_frames) == 2
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "invalid pose (10)" in warnings[0] and "missing depth (15)" in warnings[0]
    np.testing.assert_allclose(scan.infos[2].K, scale_intrinsics(K_COLOR, (96, 64), (64, 48)))
    np.testing.assert_allclose(scan.infos[2].cam_to_world, _pose(20))
    frame = scan[2]
    assert frame.color.shape == (48, 64, 3) and frame.depth.shape == (48, 64)
    assert frame.depth.dtype == np.float32 and frame.depth[0, 0] == pytest.approx(1.020)
    assert frame.color[0, 0, 2] == pytest.approx(40 * 20 % 256, abs=4)  # RGB order, not BGR
    np.testing.assert_array_equal(scan.mesh.vertices, MESH_V)  # file vertex order
    np.testing.assert_array_equal(scan.mesh.colors, MESH_C)
    np.testing.assert_array_equal(scan.mesh.faces, MESH_F)


def test_scannet_options_and_unreadable_frame(tmp_path):
    root = _scannet_layout(tmp_path / "scene0001_00")
    scan = open_scan(str(root), stride=2, max_frames=1, load_mesh=False)
    assert [i.index for i in scan.infos] == [0] and scan.mesh is None
    (root / "color" / "5.jpg").write_bytes(b"not a jpeg")
    scan = open_scan(str(root), intrinsics="depth")
    np.testing.assert_allclose(scan.infos[0].K, K_COLOR)
    with pytest.raises(FrameReadError):
        scan[1]
    assert [f.index for f in scan] == [0, 20]


def test_openmask3d_layout_and_intrinsic_resolution(tmp_path):
    root = _scannet_layout(tmp_path / "scene0002_00", openmask3d=True)
    assert find_loader(str(root)).name == "openmask3d"
    scan = open_scan(str(root))
    assert scan.loader == "openmask3d" and [i.index for i in scan.infos] == [0, 5, 20]
    np.testing.assert_allclose(scan.infos[0].K, scale_intrinsics(K_COLOR, (96, 64), (64, 48)))
    scan = open_scan(str(root), intrinsic_resolution=(192, 128))
    np.testing.assert_allclose(scan.infos[0].K, scale_intrinsics(K_COLOR, (192, 128), (64, 48)))
    assert scan.mesh.num_vertices == 4
    scan = open_scan(str(root), intrinsic_resolution="192x128")  # CLI-style string
    np.testing.assert_allclose(scan.infos[0].K, scale_intrinsics(K_COLOR, (192, 128), (64, 48)))
    with pytest.raises(InputError, match=r"looks swapped.*pass \(192, 128\)"):
        open_scan(str(root), intrinsic_resolution=(128, 192))  # (H, W) by mistake


def _threerscan_layout(scan_dir):
    seq = scan_dir / "sequence"
    seq.mkdir(parents=True)
    (seq / "_info.txt").write_text(
        "m_versionNumber = 4\nm_sensorName = StructureSensor\nm_colorWidth = 96\nm_colorHeight = 54\n"
        "m_depthWidth = 32\nm_depthHeight = 24\nm_depthShift = 1000\n"
        "m_calibrationColorIntrinsic = 90 0 48 0 0 91 27 0 0 0 1 0 0 0 0 1\n"
        "m_calibrationDepthIntrinsic = 30 0 16 0 0 31 12 0 0 0 1 0 0 0 0 1\nm_frames.size = 4\n"
    )
    for i in range(4):
        if i != 2:
            _write_rgb(seq / f"frame-{i:06d}.color.jpg", _color(96, 54, i))
        _write_depth(seq / f"frame-{i:06d}.depth.pgm", np.full((24, 32), 2000 + i))
        _write_matrix(seq / f"frame-{i:06d}.pose.txt", np.full((4, 4), np.nan) if i == 1 else _pose(i))
    (scan_dir / "mesh.refined.v2.obj").write_text(
        "# obj\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nvt 0 0\nf 1/1 2/1 3/1 4/1\n"
    )


def test_3rscan_layout(tmp_path):
    _threerscan_layout(tmp_path / "scan-a")
    for path in (tmp_path / "scan-a", tmp_path / "scan-a" / "sequence"):
        scan = open_scan(str(path))
        assert scan.loader == "3rscan" and scan.name == "scan-a"
        assert [i.index for i in scan.infos] == [0, 3] and len(scan.skipped_frames) == 2
    K = np.array([[30.0, 0, 16], [0, 31, 12], [0, 0, 1]])
    np.testing.assert_allclose(scan.infos[1].K, K)
    np.testing.assert_allclose(scan.infos[1].cam_to_world, _pose(3))
    frame = scan[1]
    assert frame.color.shape == (24, 32, 3) and frame.depth[5, 5] == pytest.approx(2.003)
    assert scan.mesh.num_vertices == 4 and scan.mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert scan.mesh.colors[3].tolist() == [255, 255, 255]


def _tum_layout(root):
    """RGB 10.000 and 10.030 both nearest to depth 10.018 (which only 10.030 gets: greedy by |Δt|)."""
    rgb = ["10.000000", "10.030000", "10.100000", "10.200000"]
    depth = ["10.018000", "10.045000", "10.101000", "10.205000"]
    for k, s in enumerate(rgb):
        _write_rgb(root / "rgb" / f"{s}.png", _color(64, 48, k))
    for k, s in enumerate(depth):
        _write_depth(root / "depth" / f"{s}.png", np.full((48, 64), 5000 + 500 * k))
    (root / "rgb.txt").write_text("# color images\n# file\n# timestamp filename\n"
                                  + "".join(f"{s} rgb/{s}.png\n" for s in rgb))
    (root / "depth.txt").write_text("# depth maps\n" + "".join(f"{s} depth/{s}.png\n" for s in depth))
    q90 = Rotation.from_euler("z", 90, degrees=True).as_quat()
    (root / "groundtruth.txt").write_text(
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n"
        "10.0200 0 0 0 0 0 0 1\n"
        f"10.0400 0.2 0 0 {q90[0]} {q90[1]} {q90[2]} {q90[3]}\n"
        "10.1100 1 2 3 0 0 0 1\n"
    )
    return root


def test_tum_association_and_poses(tmp_path, caplog):
    root = _tum_layout(tmp_path / "rgbd_dataset_freiburg2_test")
    assert find_loader(str(root)).name == "tum"
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_scan(str(root))
    assert [i.name for i in scan.infos] == ["10.030000", "10.100000", "10.200000"]
    assert [i.timestamp for i in scan.infos] == [10_030_000_000, 10_100_000_000, 10_200_000_000]
    assert len(scan.skipped_frames) == 1 and "10.000000" in scan.skipped_frames[0]
    assert scan[0].depth[0, 0] == pytest.approx(1.0)  # depth 10.018 (k=0), not 10.045
    assert scan[1].depth[0, 0] == pytest.approx(1.2)
    T = scan.infos[0].cam_to_world  # halfway between the samples at 10.02 and 10.04
    np.testing.assert_allclose(T[:3, 3], [0.1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_euler("z", 45, degrees=True).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(scan.infos[1].cam_to_world[:3, 3], [1, 2, 3])  # nearest within 0.02 s
    assert scan.infos[2].cam_to_world is None  # no ground truth near: kept, unposed
    np.testing.assert_allclose(scan.infos[0].K, scale_intrinsics(
        np.array([[520.9, 0, 325.1], [0, 521.0, 249.7], [0, 0, 1]]), (640, 480), (64, 48)))
    assert TUM_INTRINSICS["fr1"] == (517.3, 516.5, 318.6, 255.3)
    scan = open_scan(str(root), intrinsics="500,501,32,24", max_dt=0.05)
    np.testing.assert_allclose(scan.infos[0].K, [[50.0, 0, 3.2], [0, 50.1, 2.4], [0, 0, 1]])
    assert len(scan) == 4  # with a 0.05 s window 10.000 gets depth 10.045


def test_associate_is_nearest_unique():
    a = np.array([0.0, 0.030, 0.100])
    b = np.array([0.018, 0.045, 0.1005, 0.5])
    assert associate(a, b, 0.02) == [(1, 0), (2, 2)]
    assert associate(a, b[::-1], 0.02) == [(1, 3), (2, 1)]
    assert associate(np.array([1.0]), np.array([1.02]), 0.02) == []  # strictly below the tolerance


def test_redwood_real_frames_and_pose_direction(redwood_dir):
    scan = open_scan(str(redwood_dir))
    assert scan.loader == "redwood" and len(scan) == 5 and scan.has_poses
    np.testing.assert_allclose(scan.infos[0].K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    assert scan.resolution == (640, 480)
    f0, f4 = scan[0], scan[4]
    assert f0.depth.max() == pytest.approx(2.702) and 0.10 < (f0.depth == 0).mean() < 0.15

    def photometric(T_0_to_4: np.ndarray) -> float:
        v, u = np.nonzero(f0.depth > 0)
        z = f0.depth[v, u]
        K = f0.K
        p = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z, np.ones_like(z)])
        q = T_0_to_4 @ p
        ok = q[2] > 0.1
        u4 = np.round(K[0, 0] * q[0, ok] / q[2, ok] + K[0, 2]).astype(int)
        v4 = np.round(K[1, 1] * q[1, ok] / q[2, ok] + K[1, 2]).astype(int)
        inside = (u4 >= 0) & (u4 < 640) & (v4 >= 0) & (v4 < 480)
        g0 = cv2.cvtColor(f0.color, cv2.COLOR_RGB2GRAY).astype(float)[v[ok][inside], u[ok][inside]]
        g4 = cv2.cvtColor(f4.color, cv2.COLOR_RGB2GRAY).astype(float)[v4[inside], u4[inside]]
        return float(np.abs(g0 - g4).mean())

    with_poses = photometric(f4.world_to_cam @ f0.cam_to_world)
    identity = photometric(np.eye(4))
    assert with_poses < 6.0 and identity > 2.5 * with_poses


def test_redwood_fallbacks_and_missing_depth(redwood_dir, tmp_path):
    root = tmp_path / "redwood"
    shutil.copytree(redwood_dir, root)
    (root / "trajectory.log").unlink()
    (root / "depth" / "00002.png").unlink()
    scan = open_scan(str(root))
    assert scan.pose_source == "redwood odometry.log"
    assert [i.index for i in scan.infos] == [0, 1, 3, 4] and len(scan.skipped_frames) == 1
    np.testing.assert_allclose(scan.infos[0].cam_to_world[:3, 3], [2, 2, -0.3])
    frame3 = scan[2]  # paired by id: frame 3's colour, not frame 2's
    ref = cv2.cvtColor(cv2.imread(str(root / "color" / "00003.jpg")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(frame3.color, ref)
    (root / "odometry.log").unlink()
    (root / "camera_primesense.json").unlink()
    scan = open_scan(str(root), loader="redwood")
    assert not scan.has_poses and all(i.cam_to_world is None for i in scan.infos)
    np.testing.assert_allclose(scan.infos[0].K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])


def test_empty_or_unusable_folders_are_one_line_errors(tmp_path):
    with pytest.raises(InputError) as err:
        open_scan(str(tmp_path))
    assert "\n" not in str(err.value)
    for loader in ("scannet", "openmask3d", "3rscan", "redwood", "tum"):
        with pytest.raises(InputError) as err:
            open_scan(str(tmp_path), loader=loader)
        assert "\n" not in str(err.value)
    root = _scannet_layout(tmp_path / "scene0003_00", ids=(10,))
    with pytest.raises(InputError, match="no usable frame: 1 invalid pose"):
        open_scan(str(root))
