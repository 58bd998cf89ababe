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
import rerun.blueprint as rrb  # noqa: E402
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
from recorders.rerun.blueprint import default_blueprint  # noqa: E402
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
        "/",
        "/world",
        "/world/scene",
        "/world/structure_hidden",
        "/world/trajectory",
        "/world/camera",
        "/world/camera/image",
        "/world/camera/image/rgb",
        "/world/camera/image/depth",
        "/world/camera/image/segments_2d",
        "/world/camera/image/crops",
        "/world/objects/boxes",
        "/world/merges",
        "/world/merges/current",
        "/world/merges/pair",
        "/world/queries/results",
        "/pipeline/views/counts",
        "/pipeline/views/table",
        "/pipeline/crops",
        "/pipeline/merges",
        "/pipeline/summary",
        "/pipeline/stats/stage_seconds",
    ]
    missing = [p for p in expected if p not in chunks]
    assert not missing


def _columns(chunks, path: str) -> dict[str, set[tuple[str, ...]]]:
    """Component column → the sets of timelines it was logged on (() = static)."""
    out: dict[str, set[tuple[str, ...]]] = defaultdict(set)
    for ch in chunks[path]:
        names = [n for n in ch.to_record_batch().schema.names if ":" in n]
        for n in names:
            out[n].add(() if ch.is_static else tuple(sorted(ch.timeline_names)))
    return out


def test_scene_geometry_logged_once_and_every_layer_on_it(recording):
    """The geometry is one static copy; each tab's colour layer is a vertex-colour column beside it,
    on the timeline the README documents for that tab."""
    _, _, chunks = recording
    cols = _columns(chunks, "/world/scene")
    for geometry in ("Mesh3D:vertex_positions", "Mesh3D:triangle_indices", "Mesh3D:vertex_normals"):
        assert cols[geometry] == {()}, geometry
    rows = _rows(chunks, "/world/scene")
    assert sum(r.get("Mesh3D:vertex_positions") is not None for r in rows) == 1
    assert cols["Objects:vertex_colors"] == {()}
    assert cols["ObjectFeatures:vertex_colors"] == {()}
    assert cols["GtObjects:vertex_colors"] == {()} and cols["GtParts:vertex_colors"] == {()}
    assert cols["Segments:vertex_colors"] == {("merge_step", "stage")}
    assert cols["SegmentFeatures:vertex_colors"] == {("merge_step", "stage")}
    assert cols["Heatmap:vertex_colors"] == {("query", "stage")}
    for other in ("/world/mesh", "/world/objects", "/world/segments", "/world/features/objects"):
        assert other not in chunks  # no second copy of the mesh


def test_per_tab_entities_on_documented_timelines(recording):
    _, _, chunks = recording
    expect = {
        "/world/objects/boxes": {()},
        "/world/merges/current": {("merge_step", "stage")},
        "/world/merges/pair": {("merge_step", "stage")},
        "/pipeline/merges": {("merge_step", "stage")},
        "/world/queries/results": {("query", "stage")},
        "/world/queries/ranking": {("query", "stage")},
        "/world/camera/image/rgb": {("frame", "sensor_time")},
        "/pipeline/crops": {("object", "stage")},
    }
    for path, timelines in expect.items():
        got = {t for ts in _columns(chunks, path).values() for t in ts}
        assert got == timelines, (path, got)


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
    for leaf in ("heatmap", "results", "results_vertices", "ranking", "scores", "text"):
        path = f"/world/queries/{leaf}"
        assert path in chunks, path
        for ch in chunks[path]:
            # sticky time handled: no stale frame/sensor_time on query rows
            assert set(ch.timeline_names) == {"query", "stage"}, (path, ch.timeline_names)
    texts = [r["TextDocument:text"] for r in _rows(chunks, "/world/queries/text")]
    assert texts == [[q] for q in QUERIES]  # one answer per query, the next replaces it
    ranking = [r for r in _rows(chunks, "/world/queries/ranking") if r["query"] == 1][0]["TextDocument:text"][
        0
    ]
    assert "wooden \\| table" in ranking  # user text escaped in the markdown table
    labels = [r for r in _rows(chunks, "/world/queries/results") if r["query"] == 0][0]["Boxes3D:labels"]
    assert labels[0].startswith("#1 seat of the chair · ")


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


def _segment_colors(rows: list[dict]) -> dict[int | None, np.ndarray]:
    """merge step → the per-vertex packed colours of the Segments layer logged at it."""
    return {
        r.get("merge_step"): np.asarray(r["Segments:vertex_colors"])
        for r in rows
        if r.get("Segments:vertex_colors") is not None
    }


def test_segment_colours_every_kth_merge_and_the_final_result(recording):
    _, rec, chunks = recording
    by_step = _segment_colors(_rows(chunks, "/world/scene"))
    # −1: before merging; merge_every (24) > NUM_MERGES: step 0 and the last step; NUM_MERGES: renumbered result
    assert sorted(by_step) == [-1, 0, NUM_MERGES - 1, NUM_MERGES]
    pair = _rows(chunks, "/world/merges/pair")
    assert sorted(r["merge_step"] for r in pair if r.get("Points3D:positions") is not None) == list(
        range(NUM_MERGES)
    )
    current = [r for r in _rows(chunks, "/world/merges/current") if r.get("LineStrips3D:labels")]
    assert [r["LineStrips3D:labels"][0] for r in current][1].startswith("merge 1: object ")


def test_last_merge_colours_group_like_the_final_segmentation(recording):
    _, _, chunks = recording
    scan = open_scan("synthetic:small?seed=1")
    h = _hierarchy(scan)
    final = h.segment_ids.copy()
    for step in range(NUM_MERGES):
        final[final == 2 * step + 1] = 2 * step
    by_step = _segment_colors(_rows(chunks, "/world/scene"))
    for step in (NUM_MERGES - 1, NUM_MERGES):
        colors = by_step[step]
        keep = final >= 0
        pairs = set(zip(colors[keep].tolist(), final[keep].tolist(), strict=True))
        assert len(pairs) == len(set(colors[keep].tolist())) == len(np.unique(final[keep]))  # same partition
    before = by_step[-1]
    keep = h.segment_ids >= 0
    assert len(set(before[keep].tolist())) == len(np.unique(h.segment_ids[keep]))  # all distinct before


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
    rec.on_geometry(mesh, "tsdf")  # no scan mesh: the reconstruction becomes /world/scene
    rec.on_segments(mesh, h)
    ids = seg.copy()
    for step in range(4):
        ids[ids == step + 1] = 0
        rec.on_merge(step, _merge(step, h, 0, step + 1), mesh, ids)
    rec.close()
    chunks = _chunks_by_entity(out)
    assert "/world/scene" in chunks and "/world/input_mesh" not in chunks
    by_step = _segment_colors(_rows(chunks, "/world/scene"))
    assert sorted(by_step) == [-1, 0, 2, 3]  # every 2nd merge, and the last state when closing
    assert len(_rows(chunks, "/pipeline/merges")) == 4
    last = by_step[3].reshape(6, 6)[:, 0]  # one colour per grid row = per segment
    assert len(set(last[:5].tolist())) == 1 and last[5] != last[0]


def test_merges_without_segments_event(tmp_path):
    """Merges with no preceding on_segments: the first merge's ids become the base."""
    mesh, seg, h = _row_segments()
    out = tmp_path / "nosegments.rrd"
    rec = RerunRecorder(out)
    ids = seg.copy()
    for step in range(3):
        ids[ids == step + 1] = 0
        rec.on_merge(step, _merge(step, h, 0, step + 1), mesh, ids)
    rec.close()
    chunks = _chunks_by_entity(out)
    by_step = _segment_colors(_rows(chunks, "/world/scene"))
    last = by_step[max(by_step)].reshape(6, 6)[:, 0]
    assert len(set(last[[0, 2, 3]].tolist())) == 1 and len(set(last[[0, 4, 5]].tolist())) == 3


def test_merge_replay_vertices_of_each_side_equal_the_full_scan():
    from recorders.rerun.replay import MergeReplay

    rng = np.random.default_rng(0)
    replay = MergeReplay(rng.integers(-1, 50, 5000), None)
    for a, b in rng.integers(0, 60, (40, 2)):  # ids past the vertices' own grow the bookkeeping
        replay.merge(int(a), int(b))
        for side in replay.last:
            assert np.array_equal(replay.vertices_of(side), np.flatnonzero(np.isin(replay.base, side)))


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
    assert len(reader.blueprints()) == 1  # sent once, when the scene's gravity and bounds are known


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
    classes = [(i, f"c{i}", tuple(int(c) for c in colors[i])) for i in range(5)] + [
        (65535, "none", (128,) * 3)
    ]
    theirs = rr.AnnotationContext(classes).context.as_arrow_array()
    assert ours.equals(theirs)


def test_heatmap_colours_per_query(recording):
    _, _, chunks = recording
    rows = _rows(chunks, "/world/scene")
    assert sorted(r["query"] for r in rows if r.get("Heatmap:vertex_colors") is not None) == [0, 1]
    legend = _rows(chunks, "/world/queries/heatmap")[0]["TextDocument:text"][0]
    assert "viridis" in legend and "grey = unscored" in legend


def test_blueprint_tabs_map_the_scene_to_their_layer(recording):
    """One tab per question, each 3D view reading its own colour layer of the shared mesh."""
    rec = recording[1]
    bp = default_blueprint(rec._frame, ground_truth=True)
    tabs = bp.root_container
    names = [c.name for c in tabs.contents]
    assert names == [
        "objects",
        "segments & merging",
        "features",
        "query",
        "camera",
        "ground truth",
        "summary",
    ]
    layers = {}
    for tab in tabs.contents:
        for view in tab.contents:
            if isinstance(view, rrb.Spatial3DView):
                (vis,) = [v for v in [view.visualizer_overrides["/world/scene"]]]
                mapping = vis.mappings[0].source_component if vis.mappings else "Mesh3D:vertex_colors"
                layers[str(view.name)] = mapping
    assert layers["objects"] == "Objects:vertex_colors"
    assert layers["merge state"] == "Segments:vertex_colors"
    assert layers["query"] == "Heatmap:vertex_colors"
    assert layers["segment features"] == "SegmentFeatures:vertex_colors"


def test_id_boxes():
    v = np.array([[0, 0, 0], [1, 2, 3], [5, 5, 5], [9, 9, 9]], np.float32)
    ids, lo, hi = id_boxes(v, np.array([1, 1, -1, 0]))
    assert ids.tolist() == [0, 1]
    assert lo.tolist() == [[9, 9, 9], [0, 0, 0]] and hi.tolist() == [[9, 9, 9], [1, 2, 3]]
