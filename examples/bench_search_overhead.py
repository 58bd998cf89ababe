"""Where the time of one hierarchical search goes, beside a bare matrix-vector product, in one run.

    python examples/bench_search_overhead.py [--segments 10000] [--dim 256] [--repeats 2000]

For BLAS threads = 1 and the library default (threadpoolctl, same process, interleaved), prints p50/p95
latency of: the bare product t·F over the segment features plus a top-10 (`np.argpartition`), the full
`SearchIndex.search` of one segment-level query, and its stages (object and segment cosines, the
hierarchical mean, the top-10 with its tie rule, the hits).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from search3d_rec.eval.bench_fixtures import random_hierarchy, unit_rows
from search3d_rec.retrieval import SearchIndex, top_indices


def percentiles(fn, repeats: int) -> tuple[float, float]:
    """(p50, p95) in milliseconds over `repeats` calls after a warm-up."""
    for _ in range(10):
        fn()
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return 1000 * float(np.percentile(times, 50)), 1000 * float(np.percentile(times, 95))


def cases(index: SearchIndex, t: np.ndarray) -> dict:
    seg_t = index.segment_matrix
    obj = index.cosines(t, index.object_matrix, index.object_valid)
    seg = index.cosines(t, seg_t, index.segment_valid)
    mean = (obj[:, index.segment_object] + seg) * np.float32(0.5)

    def bare():
        s = t[0] @ seg_t
        top = np.argpartition(s, -10)[-10:]
        return top[np.argsort(-s[top])]

    return {
        "bare matvec + top-10": bare,
        "SearchIndex.search (segment query)": lambda: index.search(
            t, ["seat of the chair"], target="segment"
        ),
        "  object cosines": lambda: index.cosines(t, index.object_matrix, index.object_valid),
        "  segment cosines": lambda: index.cosines(t, seg_t, index.segment_valid),
        "  mean with parent object": lambda: (obj[:, index.segment_object] + seg) * np.float32(0.5),
        "  top-10 (tie rule)": lambda: top_indices(mean[0], 10),
        "  hits": lambda: index._hits("q", "segment", obj[0], mean[0], 10),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, default=10_000)
    ap.add_argument("--dim", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=2000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    index = SearchIndex.from_hierarchy(random_hierarchy(rng, args.segments, args.dim))
    t = unit_rows(rng, 1, args.dim)
    default = max(i["num_threads"] for i in threadpool_info()) if threadpool_info() else 1
    print(
        f"{args.segments} segments, dim {args.dim}, {args.repeats} repeats; BLAS default threads = {default}"
    )
    print(f"{'':38s} {'1 thread p50':>12} {'p95':>7} {'default p50':>12} {'p95':>7}  (ms)")
    rows = {}
    for threads in (1, default):
        with threadpool_limits(limits=threads):
            for name, fn in cases(index, t).items():
                rows.setdefault(name, []).extend(percentiles(fn, args.repeats))
    for name, (a50, a95, b50, b95) in rows.items():
        print(f"{name:38s} {a50:12.3f} {a95:7.3f} {b50:12.3f} {b95:7.3f}")


if __name__ == "__main__":
    main()
