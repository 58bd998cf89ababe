"""Benchmark the Rerun recorder on a synthetic room: ms per frame and per event, and the .rrd size.

    python examples/bench_recorder.py
    python examples/bench_recorder.py --scene "synthetic:office?seed=2&frames=40" --depth raw
    python examples/bench_recorder.py --pipeline --scene synthetic

Default mode: frames are rendered before timing starts, so only the recorder's cost is measured. Objects
and parts come from the room's ground truth; features, merges and query results are random stand-ins with
the shapes the pipeline produces (the recorder only reads their attributes).

`--pipeline`: the whole pipeline on the scene, back to back with a NullRecorder and with a RerunRecorder
(alternating, `--repeats` pairs): the overhead is the difference of the wall times and of the process CPU
times (all threads, so Rerun's background encoding and writing count; on a loaded machine the CPU ratio
is the steadier of the two).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import types
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("RERUN_LOG_TIME", "0")

import rerun as rr  # noqa: E402

from loaders import open_scan  # noqa: E402
from recorders.rerun import RerunRecorder, encode_depth_png, encode_jpeg  # noqa: E402
from search3d_rec.hierarchy import Hierarchy  # noqa: E402
from search3d_rec.pipeline import PipelineConfig, run_pipeline  # noqa: E402
from search3d_rec.recorder import NullRecorder  # noqa: E402

PIPELINE_QUERIES = ("chair", "seat of the chair", "wooden table")
DEFAULT_SCENE = "synthetic:living_room?seed=1&frames=60&width=640&height=480"


def hierarchy_from_gt(scan, dim: int, rng: np.random.Generator) -> Hierarchy:
    """Objects and segments from the ground truth, random unit features."""
    gt = scan.gt
    parts, first = np.unique(gt.part_instance, return_index=True)
    keep = parts >= 0
    num_segments = int(gt.part_instance.max()) + 1
    segment_object = np.zeros(num_segments, np.int32)
    segment_object[parts[keep]] = gt.object_instance[first[keep]]
    num_objects = int(gt.object_instance.max()) + 1

    def unit(n: int) -> np.ndarray:
        x = rng.normal(size=(n, dim)).astype(np.float32)
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    return Hierarchy(
        object_ids=gt.object_instance.astype(np.int32),
        segment_ids=gt.part_instance.astype(np.int32),
        segment_object=segment_object,
        num_objects=num_objects,
        object_features=unit(num_objects),
        segment_features=unit(num_segments),
    )


def fake_query(n: int, h: Hierarchy, rng: np.random.Generator) -> types.SimpleNamespace:
    scores = rng.random(h.num_segments)
    hits = [
        types.SimpleNamespace(
            rank=r,
            kind="segment",
            id=int(s),
            object_id=int(h.segment_object[s]),
            score=float(scores[s]),
            label=f"query {n} · {scores[s]:.2f}",
        )
        for r, s in enumerate(np.argsort(-scores)[:5])
    ]
    return types.SimpleNamespace(
        query=f"query {n}",
        target="segment",
        object_scores=rng.random(h.num_objects),
        segment_scores=scores,
        hits=hits,
    )


def fake_merge(
    step: int, h: Hierarchy, ids: np.ndarray, rng: np.random.Generator, mesh
) -> types.SimpleNamespace:
    alive = np.unique(ids[ids >= 0])
    a, b = (int(x) for x in rng.choice(alive, size=2, replace=False))
    ids[ids == b] = a
    return types.SimpleNamespace(
        step=step,
        object_id=int(h.segment_object[a]),
        a=a,
        b=b,
        distance=float(rng.random() * 0.05),
        cosine=float(rng.random()),
        size_a=int((ids == a).sum()),
        size_b=0,
        centroid_a=mesh.vertices[ids == a].mean(axis=0),
        centroid_b=mesh.vertices[ids == a].mean(axis=0) + 0.05,
    )


def encoder_costs(frames: list) -> dict[str, float]:
    """ms per frame of the image encodings the recorder can use."""
    out = {}
    for name, fn in (
        ("rgb: cv2 JPEG (used)", lambda f: encode_jpeg(f.color, 85)),
        ("rgb: rr.Image.compress", lambda f: rr.Image(f.color).compress(jpeg_quality=85)),
        ("depth: 16-bit PNG (default)", lambda f: encode_depth_png(f.depth)),
        ("depth: raw float32", lambda f: rr.DepthImage(f.depth, meter=1.0)),
    ):
        t0 = time.perf_counter()
        for f in frames:
            fn(f)
        out[name] = (time.perf_counter() - t0) * 1e3 / len(frames)
    return out


def run(scene: str, depth: str, merges: int, queries: int, out: Path) -> None:
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    scan = open_scan(scene)
    frames = list(scan)
    mesh = scan.mesh
    h = hierarchy_from_gt(scan, 1152, rng)
    print(
        f"scene {scene}: {len(frames)} frames {scan.resolution}, {mesh.num_vertices} vertices, "
        f"{len(mesh.faces)} faces, {h.num_objects} objects, {h.num_segments} segments "
        f"(prepared in {time.perf_counter() - t0:.1f} s)"
    )
    for name, ms in encoder_costs(frames[:10]).items():
        print(f"  {name:30s} {ms:6.2f} ms/frame")

    wall = time.perf_counter()
    rec = RerunRecorder(out, depth=depth)
    rec.on_scan(scan)
    for f in frames:
        rec.on_frame(f)
    rec.on_geometry(mesh, "given")
    rec.on_objects(mesh, h.object_ids)
    rec.on_segments(mesh, h)
    counts = rng.integers(0, 5000, size=(len(frames), h.num_objects))
    rec.on_views(
        np.arange(len(frames)), counts, [np.argsort(-counts[:, k])[:5] for k in range(h.num_objects)]
    )
    for k in range(h.num_objects):
        picks = [frames[i % len(frames)] for i in range(k, k + 15)]
        crops = [f.color[20:140, 30:150] for f in picks]
        boxes = np.array([[f.index, i % 3, 30, 20, 150, 140] for i, f in enumerate(picks)])
        rec.on_object_crops(k, crops, boxes)
    rec.on_features(mesh, h, "objects")
    for f in frames[:: max(1, len(frames) // 5)]:
        rec.on_segments2d(
            f, (rng.integers(0, 60, size=(8, 8)).repeat(f.height // 8, 0).repeat(f.width // 8, 1))
        )
    rec.on_features(mesh, h, "segments")
    ids = h.segment_ids.copy()
    for step in range(min(merges, h.num_segments - 2)):
        rec.on_merge(step, fake_merge(step, h, ids, rng, mesh), mesh, ids)
    for n in range(queries):
        rec.on_query(n, fake_query(n, h, rng), mesh, h)
    for stage in range(1, 7):
        rec.on_stage(stage, f"stage {stage}", 0.0, {"n": stage})
    t_close = time.perf_counter()
    rec.close()
    close_s = time.perf_counter() - t_close
    wall = time.perf_counter() - wall

    print_timings(rec.timings)
    print(f"close (flush + footer + rename): {close_s * 1e3:.0f} ms; recorder wall total {wall:.2f} s")
    size = out.stat().st_size
    print(
        f".rrd: {size / 1e6:.1f} MB ({size / 1e6 / max(len(frames), 1):.2f} MB per frame incl. static data)"
    )


def pipeline_overhead(
    scene: str,
    out: Path,
    *,
    encoder: Any = None,
    config: PipelineConfig | None = None,
    queries: tuple[str, ...] = PIPELINE_QUERIES,
    repeats: int = 1,
    depth: str = "png",
) -> dict[str, Any]:
    """Wall time of the whole pipeline with a NullRecorder and with a RerunRecorder (incl. `close()`).

    Runs alternate (null, rerun, rerun, null, …) so a drifting machine load hits both sides alike.
    `encoder` is passed to `run_pipeline` (None: the one `config.encoder` names). Returns medians in
    seconds, the overhead in %, the .rrd size, and the last RerunRecorder's per-event timings.
    """
    config = config or PipelineConfig()
    scan = open_scan(scene)
    walls: dict[str, list[float]] = {"null": [], "rerun": []}
    cpus: dict[str, list[float]] = {"null": [], "rerun": []}  # all threads, incl. Rerun's encoder/writer
    closes: list[float] = []  # RerunRecorder.close(): flush, footer, rename
    last: RerunRecorder | None = None
    for i in range(repeats):
        for kind in ("null", "rerun") if i % 2 == 0 else ("rerun", "null"):
            recorder = RerunRecorder(out, depth=depth) if kind == "rerun" else NullRecorder()
            t0, c0 = time.perf_counter(), time.process_time()
            result = run_pipeline(scan, config, recorder=recorder, queries=list(queries), encoder=encoder)
            t_close = time.perf_counter()
            recorder.close()
            if kind == "rerun":
                closes.append(time.perf_counter() - t_close)
            walls[kind].append(time.perf_counter() - t0)
            cpus[kind].append(time.process_time() - c0)
            if kind == "rerun":
                last = recorder
            print(
                f"  run {i}: {kind:5s} {walls[kind][-1]:7.2f} s wall, {cpus[kind][-1]:7.2f} s CPU "
                f"({len(result.merges)} merges, "
                f"{result.hierarchy.num_segments} segments after merging)",
                flush=True,
            )
    null, rerun = float(np.median(walls["null"])), float(np.median(walls["rerun"]))
    null_cpu, rerun_cpu = float(np.median(cpus["null"])), float(np.median(cpus["rerun"]))
    assert last is not None
    return {
        "null_s": null,
        "rerun_s": rerun,
        "overhead_pct": 100.0 * (rerun - null) / null,
        "null_cpu_s": null_cpu,
        "rerun_cpu_s": rerun_cpu,
        "cpu_overhead_pct": 100.0 * (rerun_cpu - null_cpu) / null_cpu,
        "recorder_events_s": sum(secs for _, secs in last.timings.values()),
        "close_s": float(np.median(closes)),
        "rrd_bytes": out.stat().st_size,
        "timings": dict(last.timings),
        "walls": walls,
        "cpus": cpus,
    }


def print_timings(timings: dict[str, tuple[int, float]]) -> None:
    """The recorder's per-event table: calls, ms per call, ms in all."""
    print(f"\n{'event':18s} {'calls':>5s} {'ms/call':>8s} {'ms total':>9s}")
    for event, (calls, secs) in sorted(timings.items()):
        print(f"{event:18s} {int(calls):5d} {secs * 1e3 / calls:8.2f} {secs * 1e3:9.1f}")


def print_pipeline(scene: str, res: dict[str, Any]) -> None:
    print(f"\npipeline on {scene}: NullRecorder {res['null_s']:.2f} s, RerunRecorder {res['rerun_s']:.2f} s")
    print(
        f"CPU time (all threads): NullRecorder {res['null_cpu_s']:.2f} s, RerunRecorder {res['rerun_cpu_s']:.2f} s "
        f"→ {res['cpu_overhead_pct']:+.1f} % (robust to other load on the machine)"
    )
    print(
        f"recorder overhead: {res['overhead_pct']:+.1f} % of the pipeline's wall time "
        f"(time inside recorder events: {res['recorder_events_s']:.2f} s = "
        f"{100 * res['recorder_events_s'] / res['null_s']:.1f} %; close: {res['close_s']:.2f} s)"
    )
    print_timings(res["timings"])
    print(f".rrd: {res['rrd_bytes'] / 1e6:.1f} MB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=None,
                        help=f"default {DEFAULT_SCENE} (with --pipeline: 'synthetic', the default room)")
    parser.add_argument("--depth", default="png", choices=("png", "raw", "none"))
    parser.add_argument("--merges", type=int, default=50)
    parser.add_argument("--queries", type=int, default=3)
    parser.add_argument(
        "--out", type=Path, default=None, help="the .rrd to write (default: a temporary file)"
    )
    parser.add_argument("--pipeline", action="store_true", help="time the whole pipeline, null vs rerun")
    parser.add_argument("--repeats", type=int, default=1, help="--pipeline: pairs of runs (medians)")
    parser.add_argument("--encoder", default=None, help="--pipeline: encoder name (default: the config's)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "bench.rrd"
        if args.pipeline:
            scene = args.scene or "synthetic"
            config = PipelineConfig(encoder=args.encoder) if args.encoder else PipelineConfig()
            res = pipeline_overhead(scene, out, config=config, repeats=args.repeats, depth=args.depth)
            print_pipeline(scene, res)
        else:
            run(args.scene or DEFAULT_SCENE, args.depth, args.merges, args.queries, out)


if __name__ == "__main__":
    main()
