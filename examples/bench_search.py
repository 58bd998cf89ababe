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

from search3d_rec.eval.bench_fixtures import grid_scene, random_hierarchy, unit_rows
from search3d_rec.retrieval import SearchIndex
from search3d_rec.segment_features.merging import merge_segments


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
