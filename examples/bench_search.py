"""Benchmark hierarchical search and semantic merging on random data.

Search: latency of one query (text already embedded) against 1k / 10k / 100k segments with random unit
features of dim 1152 (SigLIP So400m) and 256, median over repeats, using a prepared `SearchIndex` (what
`Searcher` holds). Merging: time of `merge_segments` on a flat grid
cut into square segments.

    python examples/bench_search.py [--repeats 50] [--merge 1000 3000]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Mesh
from search3d_rec.search import SearchIndex
from search3d_rec.segment_features.merging import merge_segments


def unit_rows(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    x = rng.standard_normal((n, d), dtype=np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def random_hierarchy(rng: np.random.Generator, num_segments: int, dim: int, per_object: int = 10) -> Hierarchy:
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


def median_ms(repeats: int, fn, *args, **kwargs) -> float:
    fn(*args, **kwargs)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args, **kwargs)
        times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


def bench_search(repeats: int) -> None:
    rng = np.random.default_rng(0)
    threads = os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS") or "default"
    print(f"search latency per query (median ms; text embedding excluded; BLAS threads: {threads})")
    print(f"{'segments':>9} {'dim':>5} {'segment-level':>14} {'object-level':>13} {'batch of 16 /q':>15}")
    for dim in (1152, 256):
        for n in (1_000, 10_000, 100_000):
            index = SearchIndex.from_hierarchy(random_hierarchy(rng, n, dim))
            t1 = unit_rows(rng, 1, dim)
            t16 = unit_rows(rng, 16, dim)
            q16 = [f"part of thing {i}" for i in range(16)]
            reps = max(5, repeats if n <= 10_000 else repeats // 5)
            seg = median_ms(reps, index.search, t1, ["seat of the chair"], target="segment")
            obj = median_ms(reps, index.search, t1, ["chair"], target="object")
            batch = median_ms(reps, index.search, t16, q16, target="segment") / 16
            print(f"{n:>9} {dim:>5} {seg:>14.3f} {obj:>13.3f} {batch:>15.3f}")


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
    seg_obj = ((np.arange(side * side) // side // block) * (side // block + 1)
               + (np.arange(side * side) % side) // block)
    _, seg_obj = np.unique(seg_obj, return_inverse=True)
    seg_obj = seg_obj.astype(np.int32)
    # number segments object by object, as the hierarchy does
    order = np.argsort(seg_obj, kind="stable")
    new_id = np.empty_like(order)
    new_id[order] = np.arange(order.size)
    seg_ids, seg_obj = new_id[seg_ids].astype(np.int32), seg_obj[order]
    m = int(seg_obj.max()) + 1
    feats = unit_rows(rng, m, dim)[seg_obj] + 0.07 * rng.standard_normal((seg_obj.size, dim), dtype=np.float32)
    h = Hierarchy(seg_obj[seg_ids], seg_ids, seg_obj, m,
                  segment_features=feats / np.linalg.norm(feats, axis=1, keepdims=True))
    return Mesh(verts.astype(np.float32), np.zeros((0, 3), np.int32)), h


def bench_merge(sizes: list[int]) -> None:
    rng = np.random.default_rng(0)
    print("\nsemantic merging (threshold 0.5; 10×10-vertex grid segments, 25 per object)")
    print(f"{'segments':>9} {'vertices':>9} {'merges':>7} {'seconds':>8}")
    for n in sizes:
        mesh, h = grid_scene(rng, n)
        t0 = time.perf_counter()
        _, records = merge_segments(mesh, h, threshold=0.5)
        dt = time.perf_counter() - t0
        print(f"{h.num_segments:>9} {mesh.num_vertices:>9} {len(records):>7} {dt:>8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--merge", type=int, nargs="*", default=[1000, 3000])
    args = parser.parse_args()
    bench_search(args.repeats)
    if args.merge:
        bench_merge(args.merge)


if __name__ == "__main__":
    main()
