"""RerunRecorder: write every event for a small synthetic room, read the .rrd back and check it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import types
from collections import defaultdict
from pathlib import Path

import numpy as np
import psutil
import pyarrow as pa
import pytest

os.environ.setdefault("RERUN_LOG_TIME", "0")

import rerun as rr  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from loaders import open_scan  # noqa: E402
from recorders.colors import colormap, palette, pca_rgb, rgba32  # noqa: E402
from recorders.rerun import (  # noqa: E402
    RerunRecorder,
    id_boxes,
    id_context,
    merge_text,
    viewer_command,
)
from search3d_rec.hierarchy import Hierarchy  # noqa: E402
from search3d_rec.recorder import NullRecorder, Recorder  # noqa: E402
from search3d_rec.scan import Mesh  # noqa: E402

NUM_FRAMES = 8
FRAME_EVERY = 2
SEG2D_FRAMES = (1, 4)  # frame 1 is not logged by on_frame (frame_every=2): on_segments2d must log it
NUM_MERGES = 3
QUERIES = ("seat of the chair", "wooden | table")


def _hierarchy(scan) -> Hierarchy:
    gt = scan.gt
    num_segments = int(gt.part_instance.max()) + 1
    first = np.unique(gt.part_instance, return_index=True)
    segment_object = np.zeros(num_segments, np.int32)
    keep = first[0] >= 0
    segment_object[first[0][keep]] = gt.object_instance[first[1][keep]]
    num_objects = int(gt.object_instance.max()) + 1
    rng = np.random.default_rng(0)
    return Hierarchy(
        object_ids=gt.object_instance.astype(np.int32),
        segment_ids=gt.part_instance.astype(np.int32),
        segment_object=segment_object,
        num_objects=num_objects,
        object_features=rng.normal(size=(num_objects, 16)).astype(np.float32),
        segment_features=rng.normal(size=(num_segments, 16)).astype(np.float32),
    )


def _merge(step: int, h: Hierarchy, a: int, b: int) -> types.SimpleNamespace:
    return types.SimpleNamespace(
        step=step,
        object_id=int(h.segment_object[a]),
        a=a,
        b=b,
        distance=0.031,
        cosine=0.27,
        size_a=180,
        size_b=95,
        centroid_a=np.zeros(3),
        centroid_b=np.ones(3),
    )


def _query(text: str, h: Hierarchy, rng: np.random.Generator) -> types.SimpleNamespace:
    seg_scores = rng.random(h.num_segments)
    order = np.argsort(-seg_scores)[:3]
    hits = [
        types.SimpleNamespace(
            rank=r,
            kind="segment",
            id=int(s),
            object_id=int(h.segment_object[s]),
            score=float(seg_scores[s]),
            label=f"{text} · {seg_scores[s]:.2f}",
        )
        for r, s in enumerate(order)
    ]
    return types.SimpleNamespace(
        query=text,
        target="segment",
        object_scores=rng.random(h.num_objects),
        segment_scores=seg_scores,
        hits=hits,
    )


def _renumbered(h: Hierarchy, ids: np.ndarray) -> Hierarchy:
    """The merged hierarchy as merging returns it: surviving ids renumbered 0.. in ascending order."""
    alive = np.unique(ids[ids >= 0])
    old_to_new = np.full(h.num_segments, -1)
    old_to_new[alive] = np.arange(len(alive))
    new = np.where(ids >= 0, old_to_new[np.maximum(ids, 0)], -1).astype(np.int32)
    return Hierarchy(h.object_ids, new, h.segment_object[alive], h.num_objects)


def _record_all(out: Path) -> RerunRecorder:
    scan = open_scan("synthetic:small?seed=1")
    mesh, h = scan.mesh, _hierarchy(scan)
    frames = list(scan.iter_frames(range(NUM_FRAMES)))
    rng = np.random.default_rng(1)
    rec = RerunRecorder(out, frame_every=FRAME_EVERY)
    rec.on_scan(scan)
    for f in frames:
        rec.on_frame(f)
    rec.on_geometry(mesh, "given")
    rec.on_stage(1, "geometry", 0.1, {"vertices": mesh.num_vertices})
    rec.on_objects(mesh, h.object_ids, [scan.gt.object_class_of(k) for k in range(h.num_objects)])
    rec.on_segments(mesh, h)
    counts = rng.integers(0, 500, size=(NUM_FRAMES, h.num_objects))
    rec.on_views(np.arange(NUM_FRAMES), counts, [np.argsort(-counts[:, k])[:3] for k in range(h.num_objects)])
    for k in range(h.num_objects):
        crops = [frames[i].color[10:90, 20:70] for i in range(4)]
        rec.on_object_crops(k, crops, np.array([[i, i % 3, 20, 10, 70, 90] for i in range(4)]))
    rec.on_features(mesh, h, "objects")
    for i in SEG2D_FRAMES:
        f = frames[i]
        rec.on_segments2d(
            f, (np.arange(f.width * f.height).reshape(f.height, f.width) // 4000).astype(np.int32)
        )
    rec.on_features(mesh, h, "segments")
    ids = h.segment_ids.copy()
    for step in range(NUM_MERGES):
        a, b = 2 * step, 2 * step + 1
        ids[ids == b] = a
        rec.on_merge(step, _merge(step, h, a, b), mesh, ids)
    rec.on_segments(mesh, _renumbered(h, ids), name="segments_merged")
    for n, text in enumerate(QUERIES):
        rec.on_query(n, _query(text, h, rng), mesh, h)
    rec.on_stage(6, "search", 0.2, {"queries": len(QUERIES)})
    rec.close()
    return rec


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """(path, recorder, chunks by entity) of one recording with every event."""
    out = tmp_path_factory.mktemp("rec") / "run.rrd"
    rec = _record_all(out)
    return out, rec, _chunks_by_entity(out)


def _chunks_by_entity(path) -> dict[str, list]:
    """The chunks of an .rrd file grouped by entity path."""
    chunks = defaultdict(list)
    for ch in RrdReader(str(path)).store().stream():
        chunks[ch.entity_path].append(ch)
    return chunks


def _rows(chunks, path: str) -> list[dict]:
    """All rows of an entity as dicts of column → value (timestamps as int ns)."""
    rows = []
    for ch in chunks[path]:
        rb = ch.to_record_batch()
        batch = {
            name: (col.cast(pa.int64()) if pa.types.is_timestamp(col.type) else col).to_pylist()
            for name, col in zip(rb.schema.names, rb.columns, strict=True)
        }
        n = ch.num_rows
        rows += [{k: v[i] for k, v in batch.items()} for i in range(n)]
    return rows


def test_entities_present(recording):
    _, _, chunks = recording
    expected = [
        "/world",
        "/world/mesh",
        "/world/gt/objects",
        "/world/gt/parts",
        "/world/trajectory",
        "/world/camera",
        "/world/camera/image",
        "/world/camera/image/rgb",
        "/world/camera/image/depth",
        "/world/camera/image/segments_2d",
        "/world/camera/image/crops",
        "/world/objects",
        "/world/objects/boxes",
        "/world/segments",
        "/world/merges",
        "/world/features/objects",
        "/world/features/segments",
        "/pipeline/views/counts",
        "/pipeline/views/table",
        "/pipeline/crops",
        "/pipeline/merges",
        "/pipeline/summary",
        "/pipeline/stats/stage_seconds",
    ]
    missing = [p for p in expected if p not in chunks]
    assert not missing


def test_timelines_present(recording):
    out, _, _ = recording
    names = {c.name for c in RrdReader(str(out)).store().schema().index_columns()}
    assert {"frame", "sensor_time", "stage", "merge_step", "query"} <= names
    assert "log_time" not in names  # RERUN_LOG_TIME=0 keeps the file deterministic


def test_frames_subsampled_but_segments2d_frames_logged(recording):
    _, _, chunks = recording
    frames = sorted(r["frame"] for r in _rows(chunks, "/world/camera/image/rgb"))
    expected = sorted(set(range(0, NUM_FRAMES, FRAME_EVERY)) | set(SEG2D_FRAMES))
    assert frames == expected
    seg_rows = [r for r in _rows(chunks, "/world/camera/image/segments_2d") if "frame" in r]
    assert sorted(r["frame"] for r in seg_rows) == list(SEG2D_FRAMES)


def test_query_entities_per_query(recording):
    _, _, chunks = recording
    for n in range(len(QUERIES)):
        for leaf in ("heatmap", "results", "results_vertices", "ranking", "scores", "text"):
            path = f"/queries/{n}/{leaf}"
            assert path in chunks, path
            for ch in chunks[path]:
                # sticky time handled: no stale frame/sensor_time on query rows
                assert set(ch.timeline_names) == {"query", "stage"}, (path, ch.timeline_names)
        text = _rows(chunks, f"/queries/{n}/text")[0]["TextDocument:text"]
        assert text == [QUERIES[n]]
    ranking = _rows(chunks, "/queries/1/ranking")[0]["TextDocument:text"][0]
    assert "wooden \\| table" in ranking  # user text escaped in the markdown table
    # the previous query is cleared when the next one arrives
    assert [r["query"] for r in _rows(chunks, "/queries/0") if "query" in r] == [1]


def test_merges_logged_once_with_text(recording):
    _, _, chunks = recording
    rows = _rows(chunks, "/pipeline/merges")
    assert [r["merge_step"] for r in rows] == list(range(NUM_MERGES))
    texts = [r["TextLog:text"][0] for r in rows]
    assert len(texts) == len(set(texts)) == NUM_MERGES
    assert texts[1].startswith("merge 1: object ")
    assert texts[1].endswith(" · seg 2 ← seg 3 · d=0.031 m · cos=0.27 · 180+95 verts")
    lines = _rows(chunks, "/world/merges")
    assert [len(r["LineStrips3D:strips"]) for r in lines] == [1, 2, 3]  # accumulated up to each step


def _by_step(rows: list[dict]) -> list[dict]:
    """Temporal rows ordered by merge step (rows without one last)."""
    rows = [r for r in rows if r.get("stage") is not None]
    return sorted(rows, key=lambda r: (r.get("merge_step") is None, r.get("merge_step") or 0))


def _contexts(rows: list[dict]) -> list[dict[int, tuple[int, str]]]:
    """Each row's AnnotationContext as {class id: (packed colour, label)}."""
    out = []
    for r in rows:
        if r.get("AnnotationContext:context") is None:
            continue
        entries = r["AnnotationContext:context"][0]
        out.append({e["class_id"]: (e["class_description"]["info"]["color"],
                                    e["class_description"]["info"]["label"]) for e in entries})
    return out


def test_segment_class_ids_logged_once_and_one_context_per_merge(recording):
    _, _, chunks = recording
    rows = _rows(chunks, "/world/segments")
    with_ids = [r for r in rows if r.get("Mesh3D:class_ids") is not None]
    assert len(with_ids) == 1  # the per-vertex ids never change
    assert (with_ids[0]["stage"], with_ids[0]["merge_step"]) == (3, -1)
    steps = [r.get("merge_step") for r in rows if r.get("AnnotationContext:context") is not None]
    # -1: the state before merging; one context per merge; None: the renumbered result on stage 5 only
    assert sorted(steps, key=lambda x: (x is None, x)) == [-1, *range(NUM_MERGES), None]
    assert "/world/segments_merged" not in chunks  # the merged result reuses /world/segments


def test_last_merge_context_groups_like_the_final_segmentation(recording):
    _, _, chunks = recording
    scan = open_scan("synthetic:small?seed=1")
    h = _hierarchy(scan)
    final = h.segment_ids.copy()
    for step in range(NUM_MERGES):
        final[final == 2 * step + 1] = 2 * step
    rows = _rows(chunks, "/world/segments")
    base = np.asarray(next(r for r in rows if r.get("Mesh3D:class_ids") is not None)["Mesh3D:class_ids"])
    np.testing.assert_array_equal(base, np.where(h.segment_ids < 0, 65535, h.segment_ids))
    with_context = [r for r in rows if r.get("AnnotationContext:context") is not None]
    by_step = {r.get("merge_step"): c for r, c in zip(with_context, _contexts(with_context), strict=True)}
    last = by_step[NUM_MERGES - 1]
    colors = np.array([last[int(c)][0] for c in base])
    pairs = set(zip(colors.tolist(), final.tolist(), strict=True))
    assert len(pairs) == len(set(colors.tolist())) == len(np.unique(final))  # same partition
    assert last[0][1] == last[1][1] == f"segment 0 (← 1) · object {h.segment_object[0]}"
    assert last[1][0] == last[0][0] == int(rgba32(palette(h.num_segments))[0])  # the survivor's colour
    before = by_step[-1]
    assert len({before[int(c)][0] for c in np.unique(base)}) == len(np.unique(base))  # all distinct
    renumbered = by_step[None]
    assert renumbered[1][1].startswith("segment 0 (was 0 ← 1) · object ")
    assert renumbered[3][1].startswith("segment 1 (was 2 ← 3) · object ")


def _grid_mesh(n: int = 6) -> Mesh:
    """An n × n vertex grid in the z = 0 plane, two triangles per cell."""
    xs, ys = np.meshgrid(np.arange(n, dtype=np.float32), np.arange(n, dtype=np.float32))
    vertices = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n, np.float32)], axis=1) * 0.1
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    faces = np.concatenate([np.stack([i, i + 1, i + n], 1), np.stack([i + 1, i + n + 1, i + n], 1)])
    return Mesh(vertices, faces)


def _row_segments() -> tuple[Mesh, np.ndarray, Hierarchy]:
    """The 6 × 6 grid with one segment per grid row (6 segments), all in object 0."""
    mesh = _grid_mesh()
    seg = (np.arange(mesh.num_vertices) // 6).astype(np.int32)
    return mesh, seg, Hierarchy(np.zeros_like(seg), seg, np.zeros(6, np.int32), 1)


def test_merge_every_and_reconstructed_mesh(tmp_path):
    mesh, seg, h = _row_segments()
    out = tmp_path / "small.rrd"
    rec = RerunRecorder(out, merge_every=2)
    rec.on_geometry(mesh, "tsdf")  # no scan mesh: the reconstruction becomes /world/mesh
    rec.on_segments(mesh, h)
    ids = seg.copy()
    for step in range(4):
        ids[ids == step + 1] = 0
        rec.on_merge(step, _merge(step, h, 0, step + 1), mesh, ids)
    rec.close()
    chunks = _chunks_by_entity(out)
    assert "/world/mesh" in chunks and "/world/geometry" not in chunks
    rows = _by_step(_rows(chunks, "/world/segments"))
    steps = [r["merge_step"] for r in rows if r.get("AnnotationContext:context") is not None]
    assert steps == [-1, 0, 2, 3]  # every 2nd merge, and the last state when closing
    assert len(_rows(chunks, "/pipeline/merges")) == 4
    last = _contexts(rows)[-1]
    assert {last[s][0] for s in range(5)} == {last[0][0]} and last[5][0] != last[0][0]


def test_merges_without_segments_event(tmp_path):
    """Merges with no preceding on_segments: the first merge's ids become the logged base."""
    mesh, seg, h = _row_segments()
    out = tmp_path / "nosegments.rrd"
    rec = RerunRecorder(out)
    ids = seg.copy()
    for step in range(3):
        ids[ids == step + 1] = 0
        rec.on_merge(step, _merge(step, h, 0, step + 1), mesh, ids)
    rec.close()
    chunks = _chunks_by_entity(out)
    rows = _by_step(_rows(chunks, "/world/segments"))
    assert [r["merge_step"] for r in rows if r.get("Mesh3D:class_ids") is not None] == [0]
    last = _contexts(rows)[-1]
    assert len({last[s][0] for s in (0, 2, 3)}) == 1 and len({last[s][0] for s in (0, 4, 5)}) == 3


def test_merge_text_format():
    r = types.SimpleNamespace(object_id=3, a=41, b=44, distance=0.0312, cosine=0.271, size_a=180, size_b=95)
    assert merge_text(12, r) == "merge 12: object 3 · seg 41 ← seg 44 · d=0.031 m · cos=0.27 · 180+95 verts"


def test_rrd_verify(recording):
    out, _, _ = recording
    exe = Path(sys.executable).with_name("rerun")
    env = dict(os.environ, CI="1")  # CI set: the CLI sends no usage analytics
    res = subprocess.run(
        [str(exe), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=60, env=env
    )
    assert res.returncode == 0, res.stderr
    assert "verified without error" in res.stdout + res.stderr


def test_blueprint_stored(recording):
    out, _, _ = recording
    reader = RrdReader(str(out))
    assert [r.application_id for r in reader.recordings()] == ["search3d-rec"]
    assert len(reader.blueprints()) == 1


def test_summary_lists_stages_and_recorder_cost(recording):
    _, rec, chunks = recording
    static = [r for r in _rows(chunks, "/pipeline/summary") if "stage" not in r]
    assert len(static) == 1
    text = static[0]["TextDocument:text"][0]
    assert "| 1 | geometry |" in text and "| 6 | search |" in text
    assert "on_frame" in text and rec.timings["on_frame"][0] == NUM_FRAMES


def test_output_appears_only_complete(tmp_path):
    out = tmp_path / "live.rrd"
    rec = RerunRecorder(out)
    rec.on_stage(1, "geometry", 0.0, {})
    assert not out.exists() and rec.partial.parent == tmp_path
    rec.close()
    assert out.exists() and not rec.partial.exists()
    assert len(list(tmp_path.iterdir())) == 1
    RrdReader(str(out)).store()  # has its footer


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> list[str]:
    conns = psutil.Process().net_connections(kind="tcp")
    return [c.laddr.ip for c in conns if c.status == psutil.CONN_LISTEN and c.laddr.port == port]


def test_live_server_binds_loopback_only():
    port = _free_port()
    rec = RerunRecorder(None, serve=True, port=port)
    try:
        assert rec.url.startswith(f"rerun+http://127.0.0.1:{port}")
        assert _listening(port) == ["127.0.0.1"]
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            pass
    finally:
        rec.close()
    for _ in range(100):  # the server shuts down asynchronously after disconnect
        if not _listening(port):
            break
        time.sleep(0.05)
    assert _listening(port) == []


def test_viewer_command_is_loopback():
    listen = viewer_command(9999, connect=False)
    assert listen[listen.index("--bind") + 1] == "127.0.0.1"
    assert viewer_command(9999, connect=True)[-1] == "rerun+http://127.0.0.1:9999/proxy"


def test_needs_a_destination():
    with pytest.raises(ValueError):
        RerunRecorder(None)


def test_protocol():
    assert isinstance(NullRecorder(), Recorder)
    rec = RerunRecorder.__new__(RerunRecorder)
    assert isinstance(rec, Recorder)
    NullRecorder().on_frame(None)


def test_colors_deterministic():
    p = palette(200)
    assert len({tuple(c) for c in p}) == 200
    np.testing.assert_array_equal(palette(200), p)
    c = colormap(np.array([0.0, 0.5, 1.0, np.nan]))
    assert tuple(c[0]) == (68, 1, 84) and tuple(c[2]) == (253, 231, 37) and tuple(c[3]) == (128, 128, 128)
    feats = np.random.default_rng(0).normal(size=(20, 8))
    feats[3] = 0
    rgb = pca_rgb(feats)
    np.testing.assert_array_equal(rgb, pca_rgb(feats.copy()))
    assert tuple(rgb[3]) == (128, 128, 128)
    assert rgb[np.arange(20) != 3].min(axis=0).tolist() == [0, 0, 0]
    assert rgb.max(axis=0).tolist() == [255, 255, 255]


def test_rgba32_matches_rerun_packing():
    rgb = palette(50)
    expected = rr.components.ColorBatch(rgb).as_arrow_array().to_numpy()
    np.testing.assert_array_equal(rgba32(rgb), expected)


def test_id_context_matches_rerun_construction():
    colors = palette(5)
    ours = id_context([f"c{i}" for i in range(5)], rgba32(colors)).context.as_arrow_array()
    classes = [(i, f"c{i}", tuple(int(c) for c in colors[i])) for i in range(5)] + [(65535, "none", (128,) * 3)]
    theirs = rr.AnnotationContext(classes).context.as_arrow_array()
    assert ours.equals(theirs)


def test_heatmap_geometry_once_colours_per_query(recording):
    _, _, chunks = recording
    rows = _rows(chunks, "/queries/heatmap")
    assert len([r for r in rows if r.get("Mesh3D:triangle_indices") is not None]) == 1
    assert sorted(r["query"] for r in rows if r.get("Mesh3D:vertex_colors") is not None) == [0, 1]
    legend = _rows(chunks, "/queries/0/heatmap")[0]["TextDocument:text"][0]
    assert "/queries/heatmap" in legend and "viridis" in legend


def test_id_boxes():
    v = np.array([[0, 0, 0], [1, 2, 3], [5, 5, 5], [9, 9, 9]], np.float32)
    ids, lo, hi = id_boxes(v, np.array([1, 1, -1, 0]))
    assert ids.tolist() == [0, 1]
    assert lo.tolist() == [[9, 9, 9], [0, 0, 0]] and hi.tolist() == [[9, 9, 9], [1, 2, 3]]
