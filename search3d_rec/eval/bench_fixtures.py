"""Inputs of the benchmarks, built without any loader: random hierarchies for search latency, a grid scene
for merging, a ray-cast box room for view selection, and the official release's dense view-selection
formulation that `search3d-rec bench` and examples/bench_visibility.py compare ours with."""

from __future__ import annotations

import time
import tracemalloc

import numpy as np

from search3d_rec.hierarchy import Hierarchy
from search3d_rec.object_features.views import object_visible, project, rank_views
from search3d_rec.scan import FrameInfo, Mesh, Scan


def unit_rows(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """n random unit rows of dimension d (float32)."""
    x = rng.standard_normal((n, d), dtype=np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def random_hierarchy(
    rng: np.random.Generator, num_segments: int, dim: int, per_object: int = 10
) -> Hierarchy:
    """A hierarchy of `num_segments` one-vertex segments in objects of about `per_object`, random unit
    features (the search benchmark's input; only the feature matrices matter there)."""
    m = max(1, num_segments // per_object)
    seg_obj = np.sort(rng.integers(0, m, num_segments)).astype(np.int32)
    return Hierarchy(
        object_ids=seg_obj.copy(),
        segment_ids=np.arange(num_segments, dtype=np.int32),
        segment_object=seg_obj,
        num_objects=m,
        object_features=unit_rows(rng, m, dim),
        segment_features=unit_rows(rng, num_segments, dim),
    )


def grid_scene(rng: np.random.Generator, num_segments: int, dim: int = 256, cell: int = 10, block: int = 5):
    """A flat 1 cm vertex grid cut into cell×cell-vertex square segments (each touches up to 8 others),
    grouped into objects of block×block segments; features drawn around one direction per object so
    that most, not all, neighbouring pairs merge."""
    side = int(np.ceil(np.sqrt(num_segments)))
    g = np.arange(side * cell)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    verts = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1) * 0.01
    sx, sy = xx.ravel() // cell, yy.ravel() // cell
    seg_ids = (sx * side + sy).astype(np.int32)
    seg_obj = (np.arange(side * side) // side // block) * (side // block + 1) + (
        np.arange(side * side) % side
    ) // block
    _, seg_obj = np.unique(seg_obj, return_inverse=True)
    seg_obj = seg_obj.astype(np.int32)
    # number segments object by object, as the hierarchy does
    order = np.argsort(seg_obj, kind="stable")
    new_id = np.empty_like(order)
    new_id[order] = np.arange(order.size)
    seg_ids, seg_obj = new_id[seg_ids].astype(np.int32), seg_obj[order]
    m = int(seg_obj.max()) + 1
    feats = unit_rows(rng, m, dim)[seg_obj] + 0.07 * rng.standard_normal(
        (seg_obj.size, dim), dtype=np.float32
    )
    h = Hierarchy(
        seg_obj[seg_ids],
        seg_ids,
        seg_obj,
        m,
        segment_features=feats / np.linalg.norm(feats, axis=1, keepdims=True),
    )
    return Mesh(verts.astype(np.float32), np.zeros((0, 3), np.int32)), h


def build_scene(num_objects: int, num_views: int, W: int, H: int, seed: int = 0) -> tuple[Scan, np.ndarray]:
    """Room + boxes mesh, per-vertex object ids (-1 = room) and a Scan of ray-cast RGB-D frames."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    room = o3d.geometry.TriangleMesh.create_box(10, 8, 3).subdivide_midpoint(6)
    room.triangles = o3d.utility.Vector3iVector(np.asarray(room.triangles)[:, ::-1])  # face inwards
    verts, faces, ids = (
        [np.asarray(room.vertices)],
        [np.asarray(room.triangles)],
        [np.full(len(room.vertices), -1)],
    )
    offset = len(room.vertices)
    for o in range(num_objects):
        size = rng.uniform(0.2, 0.8, 3)
        box = o3d.geometry.TriangleMesh.create_box(*size).subdivide_midpoint(4)
        pos = np.r_[rng.uniform(0.5, 9.5 - size[0]), rng.uniform(0.5, 7.5 - size[1]), rng.uniform(0, 1.5)]
        verts.append(np.asarray(box.vertices) + pos)
        faces.append(np.asarray(box.triangles) + offset)
        ids.append(np.full(len(box.vertices), o))
        offset += len(box.vertices)
    V, F, ids = np.concatenate(verts), np.concatenate(faces), np.concatenate(ids).astype(np.int32)

    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    K = np.array([[525.0, 0, W / 2 - 0.5], [0, 525.0, H / 2 - 0.5], [0, 0, 1]])
    infos, depths = [], []
    for i in range(num_views):
        eye = np.r_[rng.uniform(1, 9), rng.uniform(1, 7), 1.6]
        yaw, pitch = rng.uniform(0, 2 * np.pi), np.deg2rad(-25)
        fwd = np.r_[np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)]
        right = np.cross(fwd, [0, 0, 1])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        T = np.eye(4)
        T[:3, :3] = np.stack([right, down, fwd], 1)  # OpenCV axes: x right, y down, z forward
        T[:3, 3] = eye
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(T)), W, H
        )
        t = rc.cast_rays(rays)["t_hit"].numpy()
        dirs = rays.numpy()[..., 3:]
        z = t * (dirs @ fwd)  # ray length → z depth
        depths.append(np.where(np.isfinite(z), z, 0).astype(np.float32))
        infos.append(FrameInfo(index=i, timestamp=i, K=K, cam_to_world=T, width=W, height=H, name=str(i)))
    color = np.zeros((H, W, 3), np.uint8)
    scan = Scan("bench", "bench", infos, lambda info: (color, depths[info.index]), mesh=Mesh(V, F))
    return scan, ids


def dense_top_k(scan: Scan, object_ids: np.ndarray, num_objects: int, positions: np.ndarray, top_k: int):
    """The release's formulation: all-view projection + a dense (views × masks × H × W) boolean tensor."""
    verts = scan.mesh.vertices
    W, H = scan.resolution
    F, N = len(positions), len(verts)
    pixels = np.zeros((F, N, 2), dtype=np.int64)  # projected points of every view
    visible = np.zeros((F, N), dtype=bool)  # visibility of every point in every view
    for f, p in enumerate(positions):
        frame = scan[int(p)]
        u, v, z = project(verts, frame.K, frame.world_to_cam)
        idx, lin = object_visible(u, v, z, frame.depth)
        visible[f, idx] = True
        pixels[f, idx, 0], pixels[f, idx, 1] = lin % W, lin // W
    masks2d = np.zeros((F, num_objects, H, W), dtype=bool)
    for f in range(F):
        for o in range(num_objects):
            sel = visible[f] & (object_ids == o)
            masks2d[f, o, pixels[f, sel, 1], pixels[f, sel, 0]] = True
    counts = masks2d.sum(axis=(2, 3))
    return counts, rank_views(counts, np.asarray(positions), top_k)


def measure(fn):
    """(result, seconds, peak traced bytes) of one call."""
    tracemalloc.start()
    t = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return out, dt, peak
