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

import numpy as np

from search3d_rec.eval.bench_fixtures import build_scene, dense_top_k, measure
from search3d_rec.object_features.views import object_views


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
