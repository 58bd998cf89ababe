"""TSDF fusion with Open3D's VoxelBlockGrid: rendered scenes, the real Redwood frames, the legacy-volume bug."""

from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from search3d_rec.errors import InputError
from search3d_rec.geometry import fuse_tsdf, fuse_tsdf_with_stats
from search3d_rec.scan import FrameInfo, Mesh, Scan

REDWOOD_K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])


def redwood_scan(folder: Path) -> Scan:
    """The 5 Redwood frames: trajectory.log blocks are camera-to-world; depth in mm."""
    lines = (folder / "trajectory.log").read_text().split("\n")
    infos = []
    for k in range(5):
        pose = np.array([[float(x) for x in line.split()] for line in lines[5 * k + 1 : 5 * k + 5]])
        infos.append(FrameInfo(k, k * 33_333_333, REDWOOD_K, pose, 640, 480, f"{k:05d}"))

    def read_pixels(info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        color = cv2.imread(str(folder / "color" / f"{info.name}.jpg"), cv2.IMREAD_COLOR)[:, :, ::-1]
        depth = cv2.imread(str(folder / "depth" / f"{info.name}.png"), cv2.IMREAD_UNCHANGED)
        return color, depth.astype(np.float32) / 1000.0

    return Scan("redwood", str(folder), infos, read_pixels)


def look_at(eye, target, up=(0, 0, 1)) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes: x right, y down, z forward) looking from eye at target."""
    eye, target, up = (np.asarray(x, float) for x in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def room_mesh() -> o3d.geometry.TriangleMesh:
    """A 4 × 3 × 2.5 m room (floor and four walls, open top) with a box and a sphere in it."""
    parts = []
    for size, origin in [
        ((4, 3, 0.02), (0, 0, -0.02)),
        ((0.02, 3, 2.5), (-0.02, 0, 0)),
        ((0.02, 3, 2.5), (4, 0, 0)),
        ((4, 0.02, 2.5), (0, -0.02, 0)),
        ((4, 0.02, 2.5), (0, 3, 0)),
        ((0.8, 0.6, 0.7), (1.5, 1.2, 0)),
    ]:
        parts.append(o3d.geometry.TriangleMesh.create_box(*size).translate(origin))
    parts.append(o3d.geometry.TriangleMesh.create_sphere(0.3).translate((2.8, 1.0, 0.3)))
    mesh = parts[0]
    for p in parts[1:]:
        mesh += p
    return mesh


def rendered_scan(mesh: o3d.geometry.TriangleMesh, poses: list[np.ndarray], w=320, h=240) -> Scan:
    """Depth (and a height-coded colour) rendered by ray casting; frame 1 has no pose on purpose."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    K = np.array([[250.0, 0, (w - 1) / 2], [0, 250.0, (h - 1) / 2], [0, 0, 1]])
    infos = [FrameInfo(i, i, K, T, w, h, f"r{i}") for i, T in enumerate(poses)]
    infos.insert(1, FrameInfo(99, 99, K, None, w, h, "unposed"))

    def read_pixels(info: FrameInfo):
        T = info.cam_to_world
        rays = scene.create_rays_pinhole(K, np.linalg.inv(T), w, h)
        t = scene.cast_rays(rays)["t_hit"].numpy()
        dirs = rays.numpy()[..., 3:]
        depth = (t * (dirs @ T[:3, 2])).astype(np.float32)
        depth[~np.isfinite(depth)] = 0
        pts = rays.numpy()[..., :3] + dirs * np.where(np.isfinite(t), t, 0)[..., None]
        color = np.clip(np.stack([pts[..., 2] * 100, pts[..., 0] * 60, pts[..., 1] * 80], -1), 0, 255)
        return color.astype(np.uint8), depth

    return Scan("rendered", "test", infos, read_pixels)


def test_fused_rendered_room_lies_on_the_true_surfaces():
    mesh = room_mesh()
    poses = [
        look_at((x, y, 1.6), (2.0, 1.5, 0.4)) for x, y in [(0.4, 0.4), (3.6, 0.4), (3.6, 2.6), (0.4, 2.6)]
    ]
    poses += [
        look_at((2.0, 1.5, 1.4), target)
        for target in [(0, 1.5, 1.0), (4, 1.5, 1.0), (2, 0, 1.0), (2, 3, 1.0)]
    ]
    scan = rendered_scan(mesh, poses)
    calls = []
    fused, stats = fuse_tsdf_with_stats(scan, voxel_size=0.03, progress=lambda i, n: calls.append((i, n)))
    assert stats.integrated == 8 and stats.skipped_no_pose == 1
    assert calls[-1] == (8, 8)
    assert fused.num_vertices > 5000 and fused.faces.shape[1] == 3
    assert (
        fused.colors is not None
        and fused.colors.dtype == np.uint8
        and fused.colors.shape == (fused.num_vertices, 3)
    )
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    dist = scene.compute_distance(o3d.core.Tensor(fused.vertices)).numpy()
    assert dist.mean() < 2 * 0.03, dist.mean()
    assert np.percentile(dist, 95) < 3 * 0.03
    # colour follows the surface: red channel encodes height (100 per metre)
    high = fused.vertices[:, 2] > 1.2
    assert fused.colors[high, 0].mean() > fused.colors[fused.vertices[:, 2] < 0.3, 0].mean() + 50


def test_fused_synthetic_room_lies_on_the_true_surfaces():
    synthetic = pytest.importorskip("loaders.synthetic")
    scene = synthetic.make_scene("small", seed=0, frames=12)
    voxel = 0.03
    fused, stats = fuse_tsdf_with_stats(scene.scan(), voxel_size=voxel)
    assert stats.integrated == 12
    assert fused.num_vertices > 5000
    gt = o3d.t.geometry.RaycastingScene()
    gt.add_triangles(
        o3d.core.Tensor(scene.mesh.vertices), o3d.core.Tensor(scene.mesh.faces.astype(np.uint32))
    )
    dist = gt.compute_distance(o3d.core.Tensor(fused.vertices)).numpy()
    assert dist.mean() < 2 * voxel, dist.mean()
    assert np.median(dist) < voxel / 2
    lo, hi = scene.mesh.vertices.min(axis=0), scene.mesh.vertices.max(axis=0)
    assert np.all(fused.vertices.min(axis=0) > lo - 2 * voxel) and np.all(
        fused.vertices.max(axis=0) < hi + 2 * voxel
    )


def test_redwood_frames_fuse_into_a_room(redwood_dir):
    scan = redwood_scan(redwood_dir)
    mesh = fuse_tsdf(scan, voxel_size=0.02)
    assert 8_000 < mesh.num_vertices < 200_000
    assert mesh.faces.shape[0] > mesh.num_vertices  # a surface, not a point soup
    assert mesh.faces.max() < mesh.num_vertices
    extent = mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)
    assert 1.0 < extent.max() < 6.0 and np.sort(extent)[1] > 0.5  # room-sized, not flat, not exploded
    # every vertex lies in front of at least one camera, within the sensor's range
    in_front = np.zeros(mesh.num_vertices, bool)
    for info in scan.infos:
        cam = (np.linalg.inv(info.cam_to_world) @ np.c_[mesh.vertices, np.ones(mesh.num_vertices)].T)[:3]
        z = cam[2]
        uv = (REDWOOD_K @ cam)[:2] / np.maximum(z, 1e-6)
        inside = (z > 0.1) & (z < 3.0) & (uv[0] > -5) & (uv[0] < 645) & (uv[1] > -5) & (uv[1] < 485)
        in_front |= inside
    assert in_front.mean() > 0.99
    assert mesh.colors is not None and 50 < mesh.colors.mean() < 250


def test_fusion_without_any_pose_is_an_input_error(redwood_dir):
    scan = redwood_scan(redwood_dir)
    unposed = scan.with_infos(
        [FrameInfo(i.index, i.timestamp, i.K, None, 640, 480, i.name) for i in scan.infos]
    )
    with pytest.raises(InputError, match="pose"):
        fuse_tsdf(unposed)


def test_legacy_scalable_tsdf_still_integrates_nothing(redwood_dir):
    """open3d 0.20's legacy ScalableTSDFVolume yields an empty volume; that is why reconstruct.py uses the
    tensor VoxelBlockGrid. If this test fails, the legacy volume works again (open3d upgraded or fixed)."""
    frame = redwood_scan(redwood_dir)[0]
    vol = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=0.02, sdf_trunc=0.08, color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8
    )
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(frame.color)),
        o3d.geometry.Image(frame.depth),
        depth_scale=1.0,
        depth_trunc=5.0,
        convert_rgb_to_intensity=False,
    )
    intrinsic = o3d.camera.PinholeCameraIntrinsic(640, 480, 525.0, 525.0, 319.5, 239.5)
    vol.integrate(rgbd, intrinsic, np.linalg.inv(frame.cam_to_world))
    points = len(vol.extract_point_cloud().points)
    assert points == 0, (
        f"open3d {o3d.__version__}: the legacy ScalableTSDFVolume now integrates ({points} points) — the 0.20 "
        "bug is gone; VoxelBlockGrid stays the fusion backend, but the note in reconstruct.py can go"
    )


def test_fuse_rejects_bad_options(redwood_dir):
    with pytest.raises(InputError):
        fuse_tsdf(redwood_scan(redwood_dir), voxel_size=0)


def test_mesh_type():
    assert Mesh(np.zeros((0, 3)), np.zeros((0, 3))).num_vertices == 0


def test_voxel_hash_grows_past_a_small_initial_size(redwood_dir):
    """A hash started far too small grows by itself and gives the same mesh as the scene-sized one."""
    from search3d_rec.geometry import MIN_BLOCKS, initial_block_count

    assert initial_block_count(10) == MIN_BLOCKS and initial_block_count(5000) == 20000
    assert initial_block_count(5000, cap=8) == 8
    scan = redwood_scan(redwood_dir)
    small, _ = fuse_tsdf_with_stats(scan, voxel_size=0.03, block_count=8)
    sized, _ = fuse_tsdf_with_stats(scan, voxel_size=0.03)
    assert small.num_vertices > 1000
    assert np.array_equal(small.vertices, sized.vertices) and np.array_equal(small.faces, sized.faces)
