"""Benchmark of the Felzenszwalb segmentation (paper step 3).

    python examples/bench_parts.py [--kind living_room] [--seed 0] [--repeat 3]

Reports the first call separately (numba compiles the loops, or loads them from its cache), then the
time to segment every object of a synthetic room (k = 0.05, ≥ 100 vertices, < 30 clean-up), a ~200k- and
a 1M-vertex height field in one piece, and the whole room with ScanNet's defaults, best of `--repeat` runs
on `--threads` numba threads (default 1; the edge pass and the sort use them, same labels on any number).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from search3d_rec.objects import propose_objects
from search3d_rec.parts import segment_mesh, segment_object


def wavy_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """An n × n vertex height field with bumps (many segments, like a real scan)."""
    xs, ys = np.meshgrid(np.linspace(0, 10, n), np.linspace(0, 10, n), indexing="ij")
    zs = 0.2 * np.sin(3 * xs) * np.cos(2 * ys) + 0.05 * np.sin(17 * xs + 5 * ys)
    v = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1).astype(np.float32)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)


def best_of(repeat: int, fn) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kind", default="living_room")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    import numba

    numba.set_num_threads(max(1, min(args.threads, numba.config.NUMBA_NUM_THREADS)))
    v, f = wavy_grid(10)
    t = time.perf_counter()
    segment_mesh(v, f, 0.05, 100)
    print(f"first call (numba compile or cache load): {time.perf_counter() - t:.2f} s")

    from loaders.synthetic import make_scene

    scene = make_scene(args.kind, seed=args.seed, frames=2)
    mesh = scene.mesh
    for backend in ("gt", "geometric"):
        props = propose_objects(
            mesh, backend, gt=scene.gt, **({"seed": args.seed} if backend == "geometric" else {})
        )
        n = sum(m.size for m in props.masks)

        def run(props=props) -> int:
            return sum(int(segment_object(mesh, m).max()) + 1 for m in props.masks)

        dt, segments = best_of(args.repeat, run)
        print(
            f"{args.kind} seed {args.seed}, {backend} objects: {len(props)} objects, {n} vertices, "
            f"{segments} segments in {dt:.3f} s ({dt / n * 2e5:.3f} s per 200k vertices)"
        )

    for side in (448, 1000):
        v, f = wavy_grid(side)
        dt, labels = best_of(args.repeat, lambda v=v, f=f: segment_mesh(v, f, 0.05, 100))
        print(f"height field: {len(v)} vertices, {len(f)} faces, {labels.max() + 1} segments in {dt:.3f} s")
    dt, labels = best_of(args.repeat, lambda: segment_mesh(mesh.vertices, mesh.faces, 0.01, 20))
    print(
        f"whole synthetic room, ScanNet defaults: {mesh.num_vertices} vertices, {labels.max() + 1} "
        f"superpoints in {dt:.3f} s"
    )


if __name__ == "__main__":
    main()
