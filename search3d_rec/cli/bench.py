"""`search3d-rec bench`: stage timings, peak memory and sizes on a default and a scaled synthetic room.

Per room: loader throughput (synthetic rendering, scan-folder export + read, MCAP write + read), top-K
view selection sparse (ours) vs the official release's dense (views × masks × H × W) formulation, the
pipeline's stage timings (Felzenszwalb = "3 segments", merging = "5b merging"), the Rerun recorder's
overhead (the same pipeline with RerunRecorder vs NullRecorder), the .rrd and .s3d sizes and the peak RSS
of this process so far. With two rooms a last column gives scaled/default, so cost growth is visible.
The fused path (the default room through the Kinect sensor model, its mesh dropped, so the pipeline fuses
the frames itself) gets its own stage timings. Then encoder throughput and search latency at 1k / 10k / 100k segments (random features).

Wall-clock numbers on a shared machine vary with its load. Loader frames are timed over the first few
frames; the dense visibility runs on at most `DENSE_VIEWS` views and is extrapolated linearly (every dense
array is linear in the number of views), as examples/bench_visibility.py does. The dense baseline and the
search fixtures are `search3d_rec.eval.bench_fixtures`.
"""

from __future__ import annotations

import argparse
import math
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from search3d_rec.cli.common import DEVICES, dumps, render_table

DEFAULT_ROOM = "synthetic"  # living_room seed 0: 120 frames at 640×480, 10 objects
SCALED_ROOM = "synthetic:living_room?seed=0&frames=240&objects=20"
QUICK_ROOM = "synthetic:small?seed=1&frames=10"
FUSED_ROOM = "synthetic:living_room?seed=0&sensor=kinect"  # the default room through the Kinect model
QUICK_FUSED_ROOM = "synthetic:small?seed=1&frames=10&sensor=kinect"
WARMUP_ROOM = "synthetic:small?seed=1&frames=2&width=80&height=60"
QUERIES = ["seat of the chair", "wooden"]
SEARCH_SIZES = (1_000, 10_000, 100_000)
SIGLIP_DIM = 1152
LOADER_FRAMES = 20  # frames timed per loader
DENSE_VIEWS = 8
STAGE_NAMES = {"3 segments": "3 segments (Felzenszwalb)", "5b merging": "5b merging (semantic)"}


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _tree_mb(path: Path) -> float:
    files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]
    return sum(p.stat().st_size for p in files) / 1e6


def in_memory(scan, count: int):
    """(the first `count` frames read once, a Scan serving them from memory) — isolates writers/readers."""
    infos = scan.infos[:count]
    frames, seconds = _timed(lambda: {info.index: scan.read_pixels(info) for info in infos})
    return seconds, scan.with_infos(infos).with_reader(lambda info: frames[info.index])


def _read_all(scan) -> int:
    return sum(1 for _ in scan)


# ------------------------------------------------------------------------------------------- rooms


def bench_loaders(scan, tmp: Path) -> dict:
    """frames/s of the synthetic renderer and of the scan-folder and MCAP writers and readers."""
    from loaders import open_scan
    from loaders.export.mcap import export_mcap
    from loaders.export.scan_folder import export_scan_folder

    n = min(len(scan), LOADER_FRAMES)
    scan.read_pixels(scan.infos[0])  # the renderer's first call builds its caches
    render_s, mem = in_memory(scan, n)
    folder, export_s = _timed(lambda: export_scan_folder(mem, tmp / "folder", overwrite=True))
    read_n, read_s = _timed(lambda: _read_all(open_scan(str(folder))))
    log, mcap_write_s = _timed(lambda: export_mcap(mem, tmp / "log.mcap", compressed=True, compressed_depth="png"))
    mcap_n, mcap_read_s = _timed(lambda: _read_all(open_scan(str(log))))
    return {
        "synthetic render frames/s": n / render_s,
        "scan folder export frames/s": n / export_s,
        "scan folder read frames/s": read_n / read_s,
        "scan folder MB": _tree_mb(folder),
        "MCAP write frames/s": n / mcap_write_s,
        "MCAP read frames/s": mcap_n / mcap_read_s,
        "MCAP MB": _tree_mb(log),
    }


def bench_visibility(scan, frame_step: int = 5, top_k: int = 5) -> dict:
    """Top-K view selection of the GT objects: sparse (ours) vs dense (release), time and traced memory."""
    from search3d_rec.eval.bench_fixtures import dense_top_k, measure
    from search3d_rec.eval.ground_truth import gt_hierarchy
    from search3d_rec.object_features.views import object_views, sample_positions

    positions = sample_positions(len(scan), frame_step)
    _, mem = in_memory(scan, int(positions.max()) + 1)
    gt_tree = gt_hierarchy(scan.mesh, scan.gt)
    ids, m = gt_tree.object_ids, gt_tree.num_objects
    object_views(mem, ids, m, positions[:1], top_k=top_k)  # numba compile / cache load
    out = {"views": int(len(positions)), "objects": m}
    _, sparse_s, sparse_b = measure(lambda: object_views(mem, ids, m, positions, top_k=top_k))
    nd = min(len(positions), DENSE_VIEWS)
    _, dense_s, dense_b = measure(lambda: dense_top_k(mem, ids, m, positions[:nd], top_k))
    scale = len(positions) / nd
    out.update({
        "sparse s": sparse_s, "dense s (extrapolated)": dense_s * scale, "dense/sparse time": dense_s * scale / sparse_s,
        "sparse MiB": sparse_b / 2**20, "dense MiB (extrapolated)": dense_b * scale / 2**20,
        "dense/sparse memory": dense_b * scale / max(sparse_b, 1),
    })
    return out


def bench_pipeline(scan, encoder, tmp: Path) -> dict:
    """Stage timings (NullRecorder run) and the RerunRecorder run's overhead, .rrd and .s3d sizes."""
    from recorders.rerun import RerunRecorder
    from search3d_rec.pipeline import PipelineConfig, run_pipeline
    from search3d_rec.recorder import NullRecorder

    config = PipelineConfig(encoder=encoder.name)
    s3d = tmp / "scene.s3d"
    result, null_s = _timed(lambda: run_pipeline(scan, config, recorder=NullRecorder(), queries=QUERIES,
                                                 encoder=encoder, scene_out=str(s3d)))
    rrd = tmp / "run.rrd"

    def recorded():
        recorder = RerunRecorder(rrd)
        run_pipeline(scan, config, recorder=recorder, queries=QUERIES, encoder=encoder,
                     scene_out=str(tmp / "scene_rec.s3d"))
        recorder.close()

    _, rerun_s = _timed(recorded)
    session = bench_session(s3d, encoder, tmp / "session.rrd")
    out = {f"stage {STAGE_NAMES.get(name, name)} s": seconds for name, seconds in result.timings.items()}
    out.update({
        "segments": result.counts.get("segments"), "merges": result.counts.get("merges", 0),
        "pipeline s (NullRecorder)": null_s, "pipeline s (RerunRecorder)": rerun_s,
        "recorder overhead %": 100 * (rerun_s - null_s) / null_s,
        ".rrd MB": rrd.stat().st_size / 1e6, ".s3d MB": s3d.stat().st_size / 1e6,
    })
    out.update({k: v for k, v in session.items() if k.startswith("session")})
    return out


def session_queries(count: int) -> list[str]:
    """Distinct questions for a session: part-of-object phrases and object names, interleaved."""
    from loaders.synthetic import OBJECT_PARTS

    parts = _catalogue_queries(count)
    names = list(OBJECT_PARTS)
    return [q for pair in zip(parts, names * (count // max(len(names), 1) + 1), strict=False) for q in pair][:count]


def bench_session(scene_path: Path, encoder, rrd: Path, count: int = 30) -> dict:
    """An interactive session on a scene file, as `query --interactive --out` runs it (the viewer excluded):
    loading the scene and logging it once, then `count` distinct questions, each text encoding + search +
    recording to the .rrd. The first question is reported apart from the rest (ms); wall time and the
    process's CPU time (a busy machine inflates the first, not the second)."""
    from recorders.rerun.live import LiveQueryRecorder
    from search3d_rec.cli.session import QuerySession
    from search3d_rec.scenefile import load_scene

    scene, load_s = _timed(lambda: load_scene(scene_path))
    recorder = LiveQueryRecorder(rrd)
    _, show_s = _timed(lambda: recorder.show_scene(scene.mesh, scene.hierarchy))
    session = QuerySession(scene, encoder, recorder=recorder)
    totals, cpu, parts = [], [], {"encode": [], "search": [], "record": []}
    for q in session_queries(count):
        c0 = time.process_time()
        answer, seconds = _timed(lambda q=q: session.ask(q))
        cpu.append(1000 * (time.process_time() - c0))  # every thread of this process, the SDK's included
        totals.append(1000 * seconds)
        for k in parts:
            parts[k].append(answer.timings_ms[k])
    recorder.close()
    rest = np.asarray(totals[1:])
    out = {
        "session scene load s": load_s, "session scene logged once s": show_s,
        "session first query ms": totals[0],
        "session query p50 ms": float(np.median(rest)), "session query p95 ms": float(np.percentile(rest, 95)),
        "session query max ms": float(rest.max()), "session questions": len(totals),
        "session query CPU p50 ms": float(np.median(cpu[1:])), "session first query CPU ms": cpu[0],
    }
    for k, values in parts.items():
        out[f"session {k} p50 ms"] = float(np.median(values[1:]))
        out[f"session first {k} ms"] = float(values[0])
    return out


def bench_room(uri: str, encoder) -> dict:
    """Every per-room section for one synthetic room."""
    from loaders import open_scan

    scan, generate_s = _timed(lambda: open_scan(uri))
    parts = np.asarray(scan.gt.part_instance)
    out = {
        "frames": len(scan), "resolution": "×".join(map(str, scan.resolution)),
        "vertices": scan.mesh.num_vertices, "faces": int(len(scan.mesh.faces)),
        "gt objects": int(len(np.unique(scan.gt.object_instance[scan.gt.object_instance >= 0]))),
        "gt parts": int(len(np.unique(parts[parts >= 0]))), "room generation s": generate_s,
    }
    with tempfile.TemporaryDirectory(prefix="s3d-bench-") as tmp:
        out.update(bench_loaders(scan, Path(tmp)))
        out.update({f"visibility {k}": v for k, v in bench_visibility(scan).items()})
        out.update(bench_pipeline(scan, encoder, Path(tmp)))
    out["peak RSS MB (process so far)"] = peak_rss_mb()
    return out


def bench_fused(uri: str, encoder) -> dict:
    """The headline path: the room's mesh dropped, so the pipeline TSDF-fuses the (sensor-model) frames
    itself; stage timings and end to end with and without the Rerun recorder."""
    from loaders import open_scan

    scan = open_scan(uri).with_mesh(None)
    out = {"frames": len(scan), "resolution": "×".join(map(str, scan.resolution))}
    with tempfile.TemporaryDirectory(prefix="s3d-bench-fused-") as tmp:
        out.update(bench_pipeline(scan, encoder, Path(tmp)))
    return out


# ------------------------------------------------------------------------------ encoder and search


def _catalogue_queries(count: int) -> list[str]:
    from loaders.synthetic import COLORS, OBJECT_PARTS

    texts = [f"{c} {p} of the {o}" for o, parts in OBJECT_PARTS.items() for p in parts for c in COLORS]
    return texts[:count]


def bench_encoder(encoder, quick: bool) -> dict:
    """Image crops/s (crops of a rendered frame, varied boxes) and ms per new text query."""
    from loaders import open_scan

    frame = open_scan(WARMUP_ROOM.replace("width=80&height=60", "width=320&height=240"))[0]
    rng = np.random.default_rng(0)
    crops = []
    for _ in range(16 if quick else 128):
        x1, y1 = rng.integers(0, 200), rng.integers(0, 140)
        crops.append(frame.color[y1 : y1 + rng.integers(40, 100), x1 : x1 + rng.integers(40, 120)])
    encoder.encode_images(crops[:2])  # warm-up
    _, image_s = _timed(lambda: encoder.encode_images(crops))
    texts = _catalogue_queries(8 if quick else 64)
    _, text_s = _timed(lambda: encoder.encode_texts(texts))
    return {"encoder": encoder.name, "dim": int(encoder.dim), "crops/s": len(crops) / image_s,
            "ms per text query": 1000 * text_s / len(texts)}


def _median_best_ms(repeats: int, fn) -> tuple[float, float]:
    """(median, best) ms of `repeats` calls after one warm-up call."""
    fn()
    times = [_timed(fn)[1] for _ in range(repeats)]
    return 1000 * float(np.median(times)), 1000 * float(np.min(times))


def bench_search(dims: list[int], sizes: tuple[int, ...], repeats: int) -> list[dict]:
    """Latency of one embedded query against random hierarchies, segment and object level."""
    from search3d_rec.eval.bench_fixtures import random_hierarchy, unit_rows
    from search3d_rec.retrieval import SearchIndex

    rng = np.random.default_rng(0)
    rows = []
    for dim in dims:
        for n in sizes:
            index = SearchIndex.from_hierarchy(random_hierarchy(rng, n, dim))
            text = unit_rows(rng, 1, dim)
            reps = max(3, repeats if n <= 10_000 else repeats // 4)
            seg = _median_best_ms(reps, lambda i=index, t=text: i.search(t, QUERIES[:1], target="segment"))
            obj = _median_best_ms(reps, lambda i=index, t=text: i.search(t, ["chair"], target="object"))
            rows.append({"segments": n, "dim": dim, "segment-level ms": seg[0], "segment-level best ms": seg[1],
                         "object-level ms": obj[0], "object-level best ms": obj[1]})
    return rows


# --------------------------------------------------------------------------------------------- CLI


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="stage timings, memory and sizes on synthetic rooms")
    p.add_argument("--quick", action="store_true", help="the small room only, fewer repeats (a smoke test)")
    p.add_argument("--encoder", default="demo", help="encoder spec for the pipeline runs")
    p.add_argument("--device", default="auto", choices=DEVICES)
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")


def run(args: argparse.Namespace, encoder=None) -> int:
    """Run every section and print the report; `encoder` overrides `--encoder` (tests)."""
    import sys

    from search3d_rec.pipeline import PipelineConfig, run_pipeline

    if encoder is None:
        from search3d_rec.encoders import get_encoder

        encoder = get_encoder(args.encoder, device=args.device)
    for q in QUERIES:
        encoder.check_query(q)
    quiet = getattr(args, "quiet", False) or args.json
    from loaders import open_scan

    run_pipeline(open_scan(WARMUP_ROOM), PipelineConfig(objects="gt"), encoder=encoder)  # JIT caches, imports
    rooms = {"small": QUICK_ROOM} if args.quick else {"default": DEFAULT_ROOM, "scaled": SCALED_ROOM}
    report: dict = {"rooms": {}, "uris": rooms}
    for name, uri in rooms.items():
        if not quiet:
            print(f"benchmarking {uri} …", file=sys.stderr)
        report["rooms"][name] = bench_room(uri, encoder)
    fused_uri = QUICK_FUSED_ROOM if args.quick else FUSED_ROOM
    if not quiet:
        print(f"benchmarking the fused path of {fused_uri} …", file=sys.stderr)
    report["fused"] = {"uri": fused_uri, **bench_fused(fused_uri, encoder)}
    report["encoder"] = bench_encoder(encoder, args.quick)
    dims = sorted({int(encoder.dim)} | (set() if args.quick else {SIGLIP_DIM}))
    report["search"] = bench_search(dims, SEARCH_SIZES[:2] if args.quick else SEARCH_SIZES, 5 if args.quick else 40)
    if args.json:
        print(dumps(report))
    else:
        print(format_report(report))
    return 0


def _blas_threads() -> str:
    import os

    return os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS") or "default"


def _fmt(value) -> str:
    if isinstance(value, str):
        return value
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, int | np.integer):
        return f"{int(value):,}"
    return f"{value:,.3g}" if abs(value) < 100 else f"{value:,.0f}"


def _table(title: str, columns: list[str], rows: list[list]) -> str:
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for i, c in enumerate(columns):
        table.add_column(c, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*[_fmt(v) for v in row])
    return render_table(table, 120)


def format_report(report: dict) -> str:
    """Rich tables: one per-room table (with scaled/default when two rooms), encoder, search latency."""
    names = list(report["rooms"])
    keys = list(dict.fromkeys(k for r in report["rooms"].values() for k in r))
    rows = []
    for k in keys:
        values = [report["rooms"][n].get(k) for n in names]
        row = [k, *values]
        if len(names) == 2:
            a, b = values
            numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
            row.append(b / a if numeric and a else None)
        rows.append(row)
    uris = ", ".join(f"{n} = {u}" for n, u in report["uris"].items())
    columns = ["metric", *names] + (["scaled/default"] if len(names) == 2 else [])
    parts = [_table(f"rooms ({uris})", columns, rows)]
    if "fused" in report:
        fused = dict(report["fused"])
        parts.append(_table(f"fused path: mesh dropped, TSDF fusion in the pipeline ({fused.pop('uri')})",
                            ["metric", "value"], [[k, v] for k, v in fused.items()]))
    enc = report["encoder"]
    parts.append(_table(f"encoder {enc['encoder']} (dim {enc['dim']})", ["metric", "value"],
                        [["crops/s", enc["crops/s"]], ["ms per text query", enc["ms per text query"]]]))
    if report["search"]:
        columns = ["segments", "dim", "segment-level ms", "segment-level best ms", "object-level ms",
                   "object-level best ms"]
        parts.append(_table(f"search latency per query (median and best ms of repeats, text embedding excluded; "
                            f"BLAS threads: {_blas_threads()})", columns,
                            [[r[c] for c in columns] for r in report["search"]]))
    return "\n".join(parts)

