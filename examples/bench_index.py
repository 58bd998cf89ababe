"""Fleet index benchmark: build time, disk size, query latency, recall@10 against exact search, memory.

Synthetic feature tables with cluster structure like real vision-language features: objects are drawn
around class centres (one per ~100 objects), segments around their object, queries around a class centre
plus a shared text offset (text and image embeddings occupy different cones). 8 segments per object.
Each size runs the real index code (store + FAISS IVF-PQ + exact rerank) and, in a fresh process, the
hierarchical segment search (mode avg) and the object search; recall@10 is against brute force.

    python examples/bench_index.py --rows 10000 100000 1000000 --dims 256 1152 --work /tmp/bench_index
    python examples/bench_index.py --rows 100000 --dims 1152 --lancedb        # the LanceDB comparison
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # OpenMP spin-waiting ruins timings on a shared machine

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from search3d_rec.fleet import store
from search3d_rec.fleet.rows import OBJECT_META, SEGMENT_META, SceneRows
from search3d_rec.fleet.search import FleetSearcher

SEGMENTS_PER_OBJECT = 8
RECORDING_ROWS = 16_384  # segment rows per synthetic "recording" (generated at once: bounds its memory)
SEED = 7


def _unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def make_index(folder: Path, rows: int, dim: int) -> dict:
    """Write a synthetic index of `rows` segments; returns build timings (tables, ANN) and sizes."""
    rng = np.random.default_rng(SEED)
    n_obj = rows // SEGMENTS_PER_OBJECT
    centres = _unit(rng.standard_normal((max(n_obj // 100, 16), dim)))
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    manifest = store._empty_manifest("synthetic", dim, 0)  # ANN at every size; "exact" runs switch it off
    for table in store.META:
        for suffix in (".f16", ".meta"):
            (folder / f"{table}{suffix}").touch()
    t0 = time.perf_counter()
    for rec, start in enumerate(range(0, n_obj, RECORDING_ROWS // SEGMENTS_PER_OBJECT)):
        m = min(RECORDING_ROWS // SEGMENTS_PER_OBJECT, n_obj - start)
        cls = rng.integers(0, len(centres), m)
        obj = _unit(centres[cls] + rng.standard_normal((m, dim), np.float32) / np.float32(np.sqrt(dim)))
        parent = np.repeat(np.arange(m), SEGMENTS_PER_OBJECT)
        noise = rng.standard_normal((len(parent), dim), np.float32)
        seg = _unit(obj[parent] + np.float32(0.7 / np.sqrt(dim)) * noise)
        om = np.zeros(m, OBJECT_META)
        om["object"] = np.arange(m)
        sm = np.zeros(len(parent), SEGMENT_META)
        sm["segment"] = np.arange(len(parent))
        sm["object"] = parent
        sm["parent_row"] = parent
        sm["view_frame"] = sm["view_time"] = -1
        om["view_frame"] = om["view_time"] = -1
        rows_ = SceneRows(f"rec{rec:04d}", obj.astype(np.float16), om, seg.astype(np.float16), sm)
        store.append_rows(folder, manifest, rows_, f"rec{rec:04d}.s3d", "synthetic")
    t_tables = time.perf_counter() - t0
    tables_rss = _peak_mb()
    _reset_peak()  # the ANN build's own peak, apart from generating the synthetic tables
    t0, c0 = time.perf_counter(), time.process_time()
    store.update_ann(folder, manifest)
    t_ann, cpu_ann = time.perf_counter() - t0, time.process_time() - c0
    store.write_manifest(folder, manifest)
    np.save(
        folder / "bench_queries.npy",
        _unit(
            centres[rng.integers(0, len(centres), 200)]
            + 0.9 * _unit(rng.standard_normal((1, dim)))
            + 0.5 * _unit(rng.standard_normal((200, dim)))
        ),
    )
    size = sum(p.stat().st_size for p in folder.iterdir() if p.suffix != ".npy")
    return {
        "tables_s": t_tables,
        "ann_s": t_ann,
        "ann_cpu_s": cpu_ann,
        "disk_mb": size / 2**20,
        "tables_rss_mb": tables_rss,
        "build_rss_mb": _peak_mb(),
    }


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _peak_mb() -> float:
    """Peak resident memory since the last `_reset_peak` (Linux VmHWM), MB."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmHWM:"))


def _reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _rss_split() -> dict:
    """Current resident memory: anonymous (heap, PQ codes) and file-backed (memory-mapped table pages the
    kernel may drop at any time), MB."""
    fields = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(("RssAnon", "RssFile")):
                key, value = line.split(":")
                fields[key.strip().lower() + "_mb"] = int(value.split()[0]) / 1024
    return fields


def exact_topk(index: store.FleetIndex, text: np.ndarray, level: str, k: int = 10) -> np.ndarray:
    """Brute-force top-k rows (Q, k) of the avg segment score or the object cosine, in chunks."""
    obj = index.features("objects")
    obj_cos = np.concatenate(
        [text @ np.asarray(obj[a : a + 65536], np.float32).T for a in range(0, len(obj), 65536)], 1
    )
    if level == "object":
        return np.argsort(-obj_cos, axis=1, kind="stable")[:, :k]
    seg = index.features("segments")
    parent = np.asarray(index.meta("segments")["parent_row"])
    best = np.full((len(text), 0), 0, np.int64)
    best_s = np.zeros((len(text), 0), np.float32)
    for a in range(0, len(seg), 65536):
        s = (text @ np.asarray(seg[a : a + 65536], np.float32).T + obj_cos[:, parent[a : a + 65536]]) * 0.5
        rows = np.concatenate([best, np.broadcast_to(np.arange(a, a + s.shape[1]), s.shape)], 1)
        scores = np.concatenate([best_s, s], 1)
        order = np.argsort(-scores, axis=1, kind="stable")[:, :k]
        best, best_s = np.take_along_axis(rows, order, 1), np.take_along_axis(scores, order, 1)
    return best


def search_bench(
    folder: Path,
    exact: bool,
    refine: int | None = None,
    nprobe: int | None = None,
    queries: int | None = None,
) -> dict:
    """Latency p50/p95 and recall@10 of the index's search (run in its own process for a clean RSS)."""
    index = store.FleetIndex.open(folder)
    if exact:
        index.manifest["ann"] = {}
    for entry in index.manifest["ann"].values():  # search-time settings (they are stored at build time)
        entry["refine"] = refine or entry["refine"]
        entry["nprobe"] = nprobe or entry["nprobe"]
    text = np.load(folder / "bench_queries.npy")[: queries or None]
    searcher = FleetSearcher(index, mode="avg")
    runs = {}
    for level in ("segment", "object"):
        times, cpu, found = [], [], []
        for i in range(len(text)):
            t0, c0 = time.perf_counter(), time.process_time()
            res = searcher.search_embeddings(text[i : i + 1], ["q"], level, 10)[0]
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            found.append(res)
        runs[level] = (times, cpu, found)
    out = {"rss_mb": _rss_mb(), **_rss_split()}  # the search's peak, before the brute-force reference below
    for level, (times, cpu, found) in runs.items():
        meta = index.meta("segments" if level == "segment" else "objects")
        starts = {r["name"]: r["segments" if level == "segment" else "objects"][0] for r in index.recordings}
        got = [[starts[h.recording] + h.id for h in r.hits] for r in found]
        truth = exact_topk(index, text, level)
        recall = np.mean([len(set(g) & set(t.tolist())) / 10 for g, t in zip(got, truth, strict=True)])
        warm = np.asarray(times[5:]) * 1000
        out[level] = {
            "p50_ms": float(np.percentile(warm, 50)),
            "p95_ms": float(np.percentile(warm, 95)),
            "cpu_p50_ms": float(np.percentile(np.asarray(cpu[5:]) * 1000, 50)),
            "recall10": float(recall),
            "exact": bool(found[0].exact),
            "rows": int(len(meta)),
        }
    return out


def lancedb_bench(folder: Path, phase: str) -> dict:
    """The same augmented segment-avg vectors in LanceDB (IVF_PQ with FAISS's partitions, sub-vectors and
    training budget; refine), for the store choice. `phase` "build" writes it, "search" (a fresh process,
    like the FAISS search) times the queries."""
    import lancedb
    import pyarrow as pa

    from search3d_rec.fleet import ann

    index = store.FleetIndex.open(folder)
    rows, dim = index.rows("segments"), index.dim
    dp = ann.padded_dim(dim)
    db_dir = folder.parent / (folder.name + ".lance")
    if phase == "search":
        return _lancedb_search(index, lancedb.connect(str(db_dir)).open_table("segments"))
    shutil.rmtree(db_dir, ignore_errors=True)
    db = lancedb.connect(str(db_dir))
    t0 = time.perf_counter()
    table = None
    for a in range(0, rows, 65536):
        vec = ann.pad(index.augmented("segments_avg", a, min(a + 65536, rows)), dim)
        batch = pa.table(
            {
                "row": pa.array(np.arange(a, a + len(vec))),
                "vector": pa.FixedSizeListArray.from_arrays(pa.array(vec.reshape(-1)), dp),
            }
        )
        table = db.create_table("segments", batch) if table is None else table
        if a:
            table.add(batch)
    t_tables = time.perf_counter() - t0
    nlist = ann.default_nlist(rows)
    t0 = time.perf_counter()
    table.create_index(  # the training budget of ann.train: k-means iterations and sample size
        metric="dot",
        vector_column_name="vector",
        index_type="IVF_PQ",
        num_partitions=nlist,
        num_sub_vectors=dp // ann.SUB_DIM,
        max_iterations=ann.KMEANS_ITERATIONS,
        sample_rate=-(-max(ann.TRAIN_ROWS, ann.MIN_ROWS_PER_LIST * nlist) // nlist),
    )
    t_ann = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in db_dir.rglob("*") if f.is_file())
    return {"tables_s": t_tables, "ann_s": t_ann, "disk_mb": size / 2**20, "build_rss_mb": _rss_mb()}


def _lancedb_search(index: store.FleetIndex, table) -> dict:
    from search3d_rec.fleet import ann

    dim = index.dim
    dp = ann.padded_dim(dim)
    text = np.load(index.folder / "bench_queries.npy")
    times, cpu, found = [], [], []
    for t in text:
        q = np.concatenate([t, [1.0], np.zeros(dp - dim - 1)]).astype(np.float32)
        t0, c0 = time.perf_counter(), time.process_time()
        res = (
            table.search(q)
            .distance_type("dot")
            .nprobes(32)
            .refine_factor(40)
            .limit(10)
            .select(["row"])
            .to_arrow()
        )
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        found.append(set(res["row"].to_pylist()))
    rss = _rss_mb()  # before the brute-force reference below
    truth = exact_topk(index, text, "segment")
    recalls = [len(f & set(t.tolist())) / 10 for f, t in zip(found, truth, strict=True)]
    warm = np.asarray(times[5:]) * 1000
    return {
        "p50_ms": float(np.percentile(warm, 50)),
        "p95_ms": float(np.percentile(warm, 95)),
        "cpu_p50_ms": float(np.percentile(np.asarray(cpu[5:]) * 1000, 50)),
        "recall10": float(np.mean(recalls)),
        "rss_mb": rss,
    }


def _child(args: list[str]) -> dict:
    cmd = [sys.executable, __file__, *args]
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if done.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    p.add_argument("--dims", type=int, nargs="+", default=[256, 1152])
    p.add_argument(
        "--work", default="bench_index_work", help="folder for the synthetic indexes (deleted after)"
    )
    p.add_argument(
        "--exact-up-to", type=int, default=100_000, help="also time exact search up to this many rows"
    )
    p.add_argument("--lancedb", action="store_true", help="also measure LanceDB on the same vectors")
    p.add_argument("--keep", action="store_true")
    p.add_argument("--search-only", metavar="INDEX", help="only time searches of an index --keep left")
    p.add_argument("--refine", type=int, default=None, help="rerank top x refine candidates (search only)")
    p.add_argument("--nprobe", type=int, default=None, help="inverted lists probed (search only)")
    p.add_argument("--exact", action="store_true", help="search only: score every row (no ANN)")
    p.add_argument("--queries", type=int, default=None, help="search only: the first N of the 200 queries")
    p.add_argument("--_build", nargs=3, help=argparse.SUPPRESS)
    p.add_argument("--_search", nargs=2, help=argparse.SUPPRESS)
    p.add_argument("--_lance", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._build:
        print(json.dumps(make_index(Path(args._build[0]), int(args._build[1]), int(args._build[2]))))
        return
    if args._search:
        res = search_bench(Path(args._search[0]), args._search[1] == "exact", args.refine, args.nprobe)
        print(json.dumps(res))
        return
    if args.search_only:
        res = search_bench(Path(args.search_only), args.exact, args.refine, args.nprobe, args.queries)
        for level in ("segment", "object"):
            r = res[level]
            mode = "exact" if r["exact"] else f"refine {args.refine} nprobe {args.nprobe}"
            print(
                f"{r['rows']:>9} {level:>8} {mode}: p50 {r['p50_ms']:.2f} ms, "
                f"p95 {r['p95_ms']:.2f} ms, CPU p50 {r['cpu_p50_ms']:.2f} ms, recall@10 {r['recall10']:.3f}, "
                f"RSS {res['rss_mb']:.0f} MB (anon {res['rssanon_mb']:.0f}, file {res['rssfile_mb']:.0f})",
                flush=True,
            )
        return
    if args._lance:
        print(json.dumps(lancedb_bench(Path(args._lance[0]), args._lance[1])))
        return
    work = Path(args.work)
    print(
        f"{'rows':>9} {'dim':>5} {'level':>8} {'search':>7} {'build s':>8} {'disk MB':>8} {'p50 ms':>7} "
        f"{'p95 ms':>7} {'cpu p50':>7} {'recall@10':>9} {'RSS MB':>7} {'anon':>5} {'file':>5}",
        flush=True,
    )
    for dim in args.dims:
        for rows in args.rows:
            folder = work / f"idx_{rows}_{dim}"
            built = _child(["--_build", str(folder), str(rows), str(dim)])
            kinds = ["ann", "exact"] if rows <= args.exact_up_to else ["ann"]
            for kind in kinds:
                res = _child(["--_search", str(folder), kind])
                for level in ("segment", "object"):
                    r = res[level]
                    mode = "exact" if r["exact"] else "ivfpq"
                    print(
                        f"{r['rows']:>9} {dim:>5} {level:>8} {mode:>7} {built['tables_s'] + built['ann_s']:>8.1f} "
                        f"{built['disk_mb']:>8.0f} {r['p50_ms']:>7.2f} {r['p95_ms']:>7.2f} {r['cpu_p50_ms']:>7.2f} "
                        f"{r['recall10']:>9.3f} "
                        f"{res['rss_mb']:>7.0f} {res['rssanon_mb']:>5.0f} {res['rssfile_mb']:>5.0f}",
                        flush=True,
                    )
            if args.lancedb:
                r = _child(["--_lance", str(folder), "build"])
                r.update(_child(["--_lance", str(folder), "search"]))
                print(
                    f"{rows:>9} {dim:>5} {'segment':>8} {'lancedb':>7} {r['tables_s'] + r['ann_s']:>8.1f} "
                    f"{r['disk_mb']:>8.0f} {r['p50_ms']:>7.2f} {r['p95_ms']:>7.2f} {r['cpu_p50_ms']:>7.2f} {r['recall10']:>9.3f} "
                    f"{r['rss_mb']:>7.0f}   (LanceDB build: tables {r['tables_s']:.1f} s, index {r['ann_s']:.1f} s, "
                    f"RSS {r['build_rss_mb']:.0f} MB)",
                    flush=True,
                )
            print(
                f"   build: tables {built['tables_s']:.1f} s (RSS {built['tables_rss_mb']:.0f} MB, generating "
                f"them included), ANN {built['ann_s']:.1f} s (CPU {built['ann_cpu_s']:.1f} s), ANN build RSS "
                f"{built['build_rss_mb']:.0f} MB",
                flush=True,
            )
            if not args.keep:
                shutil.rmtree(folder, ignore_errors=True)
                shutil.rmtree(folder.parent / (folder.name + ".lance"), ignore_errors=True)


if __name__ == "__main__":
    main()
