"""Benchmark: sparse top-K view selection (search3d_rec.object_features.views) vs the release's dense formulation.

The dense baseline is written here, as the reference code does it: project every vertex into every view
and keep the (views × points) visibility, then fill a boolean (views × masks × H × W) tensor with the
visible pixels of each mask in each view, count pixels per (view, mask) and take the top-K per mask.

Scene: a 10 m × 8 m room with `--objects` boxes on the floor (each box one object, subdivided to give a
dense vertex array), `--views` cameras at head height looking around, depth rendered by Open3D ray
casting at 640×480. Frames are rendered before timing, so both methods read the same in-memory frames.
Memory is the peak traced by tracemalloc during each call (numpy registers its buffers with it).

    python examples/bench_visibility.py                    # 100 objects × 60 views at 640×480
    python examples/bench_visibility.py --dense-views 20   # dense on fewer views, extrapolated linearly
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np
import open3d as o3d

from search3d_rec.object_features.views import object_views, object_visible, project, rank_views
from search3d_rec.scan import FrameInfo, Mesh, Scan


def build_scene(num_objects: int, num_views: int, W: int, H: int, seed: int = 0) -> tuple[Scan, np.ndarray]:
    """Room + boxes mesh, per-vertex object ids (-1 = room) and a Scan of ray-cast RGB-D frames."""
    rng = np.random.default_rng(seed)
    room = o3d.geometry.TriangleMesh.create_box(10, 8, 3).subdivide_midpoint(6)
    room.triangles = o3d.utility.Vector3iVector(np.asarray(room.triangles)[:, ::-1])  # face inwards
    verts, faces, ids = [np.asarray(room.vertices)], [np.asarray(room.triangles)], [np.full(len(room.vertices), -1)]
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=100)
    ap.add_argument("--views", type=int, default=60)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--top-k", type=int, default=5)
    ap.add_argument("--dense-views", type=int, default=0, help="run dense on this many views (0 = all)")
    args = ap.parse_args()

    scan, ids = build_scene(args.objects, args.views, args.width, args.height)
    pos = np.arange(args.views)
    print(f"scene: {len(ids)} vertices, {args.objects} objects, {args.views} views at {args.width}x{args.height}")

    object_views(scan, ids, args.objects, pos[:2], top_k=args.top_k)  # warm-up: numba JIT compile/cache load
    sparse, t_s, m_s = measure(lambda: object_views(scan, ids, args.objects, pos, top_k=args.top_k))
    nd = args.dense_views or args.views
    (counts, ranked), t_d, m_d = measure(lambda: dense_top_k(scan, ids, args.objects, pos[:nd], args.top_k))
    label = "measured"
    if nd < args.views:  # every dense array is linear in the number of views
        t_d, m_d, label = t_d * args.views / nd, m_d * args.views / nd, f"extrapolated linearly from {nd} views"
    same = np.array_equal(counts, sparse.pixel_counts[:nd])
    if nd == args.views:
        same &= all(np.array_equal(pos[r], t) for r, t in zip(ranked, sparse.top_views, strict=True))
    seen = sum(len(t) > 0 for t in sparse.top_views)
    print(f"objects seen: {seen}/{args.objects}; dense and sparse counts/rankings identical: {same}")
    print(f"sparse: {t_s:8.2f} s  ({args.views / t_s:6.1f} frames/s)  peak {m_s / 2**20:9.1f} MiB")
    print(f"dense : {t_d:8.2f} s  ({args.views / t_d:6.1f} frames/s)  peak {m_d / 2**20:9.1f} MiB  [{label}]")
    print(f"ratios: {t_d / t_s:.1f}x faster, {m_s / m_d:.4f} of the dense memory ({m_d / m_s:.0f}x less)")


if __name__ == "__main__":
    main()
