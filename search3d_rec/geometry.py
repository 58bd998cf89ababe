"""Scene geometry (paper step 1): TSDF fusion of posed RGB-D frames into a coloured triangle mesh.

Uses Open3D's tensor `VoxelBlockGrid` (a sparse voxel hash), streaming one frame at a time so memory
stays bounded by the reconstructed surface, not by the recording. The hash starts at a size estimated from
the first frame's frustum (`initial_block_count`) and grows by rehashing when the surface outgrows it, so a
small scene no longer pays for a fixed 20,000 blocks (16³ voxels × 5 float32 each, ≈ 1.6 GB). The legacy
`ScalableTSDFVolume` of open3d 0.20 integrates nothing (see tests/test_reconstruct.py), so it is not used.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.scan import Mesh, Scan, is_valid_pose

log = logging.getLogger("search3d_rec")

Progress = Callable[[int, int], None]


@dataclass
class FusionStats:
    """What fusion used: frames integrated, frames skipped (no/invalid pose, unreadable) and why."""

    integrated: int = 0
    skipped_no_pose: int = 0
    skipped_unreadable: int = 0
    skipped_names: list[str] = field(default_factory=list)


def _make_grid(voxel_size: float, block_count: int, device):
    import open3d as o3d
    import open3d.core as o3c

    return o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)),
        voxel_size=voxel_size,
        block_resolution=BLOCK_RESOLUTION,
        block_count=block_count,
        device=device,
    )


BLOCK_RESOLUTION = 16
MIN_BLOCKS = 1024  # 80 MB of voxels at 16³ × 5 float32; the hash grows beyond it when needed
FIRST_FRAME_FACTOR = 4  # a room seen from all sides needs a few first frames' worth of surface


def initial_block_count(first_frame_blocks: int, cap: int | None = None) -> int:
    """Initial hash capacity: a few first frames' worth of surface blocks, at least `MIN_BLOCKS`, and at
    most `cap` when one is given (the hash still grows past it by itself)."""
    n = max(MIN_BLOCKS, FIRST_FRAME_FACTOR * int(first_frame_blocks))
    return n if cap is None else max(1, min(n, int(cap)))


def _grid_to_mesh(vbg, weight_threshold: float) -> Mesh:
    """Marching-cubes mesh of the grid as a `Mesh` (colours scaled to uint8)."""
    tmesh = vbg.extract_triangle_mesh(weight_threshold=weight_threshold).cpu()
    if "positions" not in tmesh.vertex or tmesh.vertex.positions.shape[0] == 0:
        return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8))
    verts = tmesh.vertex.positions.numpy().astype(np.float32)
    faces = (
        tmesh.triangle.indices.numpy().astype(np.int32) if "indices" in tmesh.triangle else np.zeros((0, 3))
    )
    colors = None
    if "colors" in tmesh.vertex:
        c = tmesh.vertex.colors.numpy().astype(np.float32)
        colors = np.clip(np.rint(c * 255.0), 0, 255).astype(np.uint8)
    return canonical_order(Mesh(verts, faces, colors))


def canonical_order(mesh: Mesh) -> Mesh:
    """The same mesh with vertices sorted by position and faces sorted by their vertex ids.

    VoxelBlockGrid's hash map emits blocks in a run-dependent order, so the same frames gave the same
    surface with different vertex numbering; everything downstream (object and segment ids, scene files)
    must not depend on that.
    """
    order = np.lexsort(mesh.vertices.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    faces = rank[mesh.faces]
    # Rotate each face so its smallest id comes first (winding kept), then sort the faces.
    first = np.argmin(faces, axis=1)
    faces = np.stack([faces[np.arange(len(faces)), (first + k) % 3] for k in range(3)], axis=1)
    faces = faces[np.lexsort(faces.T[::-1])]
    colors = None if mesh.colors is None else mesh.colors[order]
    return Mesh(mesh.vertices[order], faces, colors)


def fuse_tsdf_with_stats(
    scan: Scan,
    voxel_size: float = 0.02,
    sdf_trunc: float | None = None,
    depth_max: float = 5.0,
    frame_step: int = 1,
    weight_threshold: float | None = None,
    device: str = "CPU:0",
    progress: Progress | None = None,
    block_count: int | None = None,
) -> tuple[Mesh, FusionStats]:
    """`fuse_tsdf`, also returning `FusionStats`. `block_count` caps the initial hash size (default: sized
    from the first frame, see `initial_block_count`); the grid grows past it when the surface needs more."""
    import open3d as o3d
    import open3d.core as o3c

    if voxel_size <= 0 or depth_max <= 0 or frame_step < 1:
        raise InputError(
            f"fusion needs voxel_size > 0, depth_max > 0 and frame_step ≥ 1 (got {voxel_size}, {depth_max}, "
            f"{frame_step}); fix the fusion options"
        )
    sdf_trunc = 4 * voxel_size if sdf_trunc is None else sdf_trunc
    trunc_mult = float(sdf_trunc / voxel_size)
    dev = o3c.Device(device)
    vbg = None
    stats = FusionStats()

    positions = list(range(0, len(scan), frame_step))
    posed = []
    for i in positions:
        if is_valid_pose(scan.infos[i].cam_to_world):
            posed.append(i)
        else:
            stats.skipped_no_pose += 1
            stats.skipped_names.append(scan.infos[i].name or str(scan.infos[i].index))
    unreadable_before = len(scan.skipped_frames)
    no_depth = bad_K = 0
    for step, frame in enumerate(scan.iter_frames(posed)):
        depth = np.where(np.isfinite(frame.depth), frame.depth, 0.0).astype(np.float32)
        if not has_valid_intrinsics(frame.K):
            bad_K += 1
            continue
        if not np.any((depth > 0) & (depth <= depth_max)):  # Open3D would fail: "no block is touched"
            no_depth += 1
            continue
        depth_img = o3d.t.geometry.Image(o3c.Tensor(depth)).to(dev)
        color_img = o3d.t.geometry.Image(o3c.Tensor(frame.color.astype(np.float32) / 255.0)).to(dev)
        K = o3c.Tensor(np.asarray(frame.K, dtype=np.float64))
        extrinsic = o3c.Tensor(np.linalg.inv(np.asarray(frame.cam_to_world, dtype=np.float64)))
        if vbg is None:  # a probe grid only to count the first frame's blocks
            probe = _make_grid(voxel_size, 1, dev)
            first = probe.compute_unique_block_coordinates(
                depth_img, K, extrinsic, 1.0, depth_max, trunc_mult
            )
            vbg = _make_grid(voxel_size, initial_block_count(first.shape[0], block_count), dev)
            del probe, first
        coords = vbg.compute_unique_block_coordinates(depth_img, K, extrinsic, 1.0, depth_max, trunc_mult)
        vbg.integrate(coords, depth_img, color_img, K, K, extrinsic, 1.0, depth_max, trunc_mult)
        stats.integrated += 1
        if progress is not None:
            progress(step + 1, len(posed))
    stats.skipped_unreadable = len(scan.skipped_frames) - unreadable_before
    stats.skipped_names.extend(scan.skipped_frames[unreadable_before:])
    if stats.skipped_no_pose:
        log.warning("fusion skipped %d frame(s) without a valid pose", stats.skipped_no_pose)
    if (no_depth or bad_K) and stats.integrated:
        log.warning(
            "fusion skipped %d frame(s) without valid depth and %d with invalid intrinsics", no_depth, bad_K
        )
    if stats.integrated == 0:
        raise InputError(_nothing_fused(scan, len(posed), no_depth, bad_K, stats, depth_max))
    if weight_threshold is None:
        weight_threshold = 1.5 if stats.integrated >= 2 else 0.5
    return _grid_to_mesh(vbg, weight_threshold), stats


def has_valid_intrinsics(K) -> bool:
    """A pinhole K with finite, positive focal lengths (all-zero intrinsics files exist in the wild)."""
    K = np.asarray(K, dtype=np.float64)
    return bool(K.shape == (3, 3) and np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0)


def _nothing_fused(
    scan: Scan, posed: int, no_depth: int, bad_K: int, stats: FusionStats, depth_max: float
) -> str:
    """Why no frame could be fused, naming the cause a user can fix."""
    name = scan.name or scan.source
    if posed == 0:
        return f"no frame of {name} has a valid camera pose; check the poses (`search3d-rec inspect`)"
    if bad_K:
        return (
            f"{name}: the camera intrinsics are invalid (fx, fy must be > 0) in {bad_K} of {posed} frame(s); "
            "check the intrinsics file"
        )
    if no_depth:
        return (
            f"{name}: none of the {posed} frame(s) has valid depth (every pixel is 0 or beyond {depth_max:g} m); "
            "check the depth images and the depth scale (--opt depth_scale=1000 for millimetres)"
        )
    first = stats.skipped_names[0] if stats.skipped_names else "?"
    return f"{name}: no frame could be read ({stats.skipped_unreadable} unreadable; first: {first})"


def fuse_tsdf(
    scan: Scan,
    voxel_size: float = 0.02,
    sdf_trunc: float | None = None,
    depth_max: float = 5.0,
    frame_step: int = 1,
    weight_threshold: float | None = None,
    device: str = "CPU:0",
    progress: Progress | None = None,
) -> Mesh:
    """TSDF-fuse every `frame_step`-th posed frame into a triangle mesh with uint8 vertex colours.

    sdf_trunc defaults to 4 voxels. A voxel is on the surface when its integration weight (one per frame
    observing it) exceeds `weight_threshold`; the default 1.5 asks for two observations, which removes
    single-frame noise (Open3D's own default, 3, asks for four and empties short recordings; with one frame
    the default drops to 0.5). Frames without a valid pose are skipped and counted (see
    `fuse_tsdf_with_stats`); `progress(i, n)` is called after each integrated frame.
    """
    mesh, _ = fuse_tsdf_with_stats(
        scan, voxel_size, sdf_trunc, depth_max, frame_step, weight_threshold, device, progress
    )
    return mesh
