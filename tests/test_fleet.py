"""The fleet index on synthetic rows: exact search equals the per-scene scoring, the IVF-PQ path finds what
exact search finds, rows appended after the ANN was built are still searched, v1 scene files index."""

import json
import zipfile

import numpy as np

from search3d_rec.fleet import FleetIndex, FleetSearcher, store
from search3d_rec.fleet.rows import OBJECT_META, SEGMENT_META, SceneRows, boxes
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.retrieval import search as scene_search

DIM = 32


def _unit(x):
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def _rows(rng, name, n_obj, segs_per=4, centres=None):
    centres = _unit(rng.standard_normal((8, DIM))) if centres is None else centres
    obj = _unit(centres[rng.integers(0, len(centres), n_obj)] + 0.3 * rng.standard_normal((n_obj, DIM)))
    parent = np.repeat(np.arange(n_obj), segs_per)
    seg = _unit(obj[parent] + 0.3 * rng.standard_normal((len(parent), DIM)))
    seg[::7] = 0  # unseen segments score -1
    om = np.zeros(n_obj, OBJECT_META)
    om["object"] = np.arange(n_obj)
    sm = np.zeros(len(parent), SEGMENT_META)
    sm["segment"] = np.arange(len(parent))
    sm["object"] = sm["parent_row"] = parent
    return SceneRows(name, obj.astype(np.float16), om, seg.astype(np.float16), sm)


def _index(tmp_path, parts, exact_below, ann=True):
    folder = tmp_path / "idx"
    folder.mkdir()
    manifest = store._empty_manifest("demo", DIM, exact_below)
    for table in store.META:
        for suffix in (".f16", ".meta"):
            (folder / f"{table}{suffix}").touch()
    for rows in parts:
        store.append_rows(folder, manifest, rows, f"{rows.name}.s3d", rows.name)
    if ann:
        store.update_ann(folder, manifest)
    store.write_manifest(folder, manifest)
    return FleetIndex.open(folder)


def test_exact_search_matches_the_scene_search(tmp_path):
    rng = np.random.default_rng(0)
    parts = [_rows(rng, f"r{i}", 20) for i in range(3)]
    index = _index(tmp_path, parts, exact_below=10**9)
    text = _unit(rng.standard_normal((3, DIM)))
    # the same rows as one hierarchy: search3d_rec.retrieval is the reference
    feats_o = np.concatenate([p.object_features for p in parts]).astype(np.float32)
    feats_s = np.concatenate([p.segment_features for p in parts]).astype(np.float32)
    parent = np.concatenate([p.segment_meta["parent_row"] + 20 * i for i, p in enumerate(parts)])
    h = Hierarchy(
        np.zeros(0, np.int32),
        np.zeros(0, np.int32),
        parent.astype(np.int32),
        60,
        object_features=feats_o,
        segment_features=feats_s,
    )
    for mode in ("avg", "max", "segment"):
        for level in ("object", "segment"):
            ref = scene_search(h, text, ["a", "b", "c"], level, mode, top=15)
            got = FleetSearcher(index, mode=mode).search_embeddings(text, ["a", "b", "c"], level, 15)
            for r, g in zip(ref, got, strict=True):
                assert g.exact
                rows = [
                    int(np.flatnonzero([rec["name"] == x.recording for rec in index.recordings])[0])
                    for x in g.hits
                ]
                ids = [
                    x.id + (20 if level == "object" else 80) * k for x, k in zip(g.hits, rows, strict=True)
                ]
                assert ids == [x.id for x in r.hits]
                np.testing.assert_allclose([x.score for x in g.hits], [x.score for x in r.hits], atol=1e-6)


def test_ivfpq_finds_the_exact_top10_and_appended_rows(tmp_path):
    rng = np.random.default_rng(1)
    centres = _unit(rng.standard_normal((8, DIM)))
    parts = [_rows(rng, f"r{i}", 400, centres=centres) for i in range(4)]  # 1600 objects, 6400 segments
    index = _index(tmp_path, parts, exact_below=0)
    assert set(index.manifest["ann"]) == {"segments", "segments_avg"}  # objects: below the ANN minimum
    text = _unit(centres[:5] + 0.5 * rng.standard_normal((5, DIM)))
    exact = FleetSearcher(FleetIndex(index.folder, {**index.manifest, "ann": {}}), mode="avg")
    approx = FleetSearcher(index, mode="avg")
    recalls = []
    for mode in ("avg", "segment"):
        exact.mode = approx.mode = mode
        for e, a in zip(
            exact.search_embeddings(text, list("abcde"), "segment", 10),
            approx.search_embeddings(text, list("abcde"), "segment", 10),
            strict=True,
        ):
            assert e.exact and not a.exact
            key = lambda h: (h.recording, h.id)  # noqa: E731
            recalls.append(len({key(h) for h in e.hits} & {key(h) for h in a.hits}) / 10)
            assert a.hits[0].score <= e.hits[0].score + 1e-6  # reranked scores are exact scores
    assert np.mean(recalls) >= 0.95
    # rows appended without extending the ANN are scanned exactly
    probe = _rows(rng, "new", 2)
    probe.segment_features[0] = text[0].astype(np.float16)
    probe.object_features[0] = text[0].astype(np.float16)
    store.append_rows(index.folder, index.manifest, probe, "new.s3d", "new")
    store.write_manifest(index.folder, index.manifest)
    again = FleetSearcher(FleetIndex.open(index.folder), mode="avg").search_embeddings(
        text[:1], ["a"], "segment", 5
    )
    assert (again[0].hits[0].recording, again[0].hits[0].id) == ("new", 0)


def test_boxes_per_id():
    verts = np.array([[0, 0, 0], [1, 2, 3], [5, 5, 5], [-1, 0, 2]], np.float32)
    out = boxes(verts, np.array([0, 0, 1, -1]), 3)
    np.testing.assert_array_equal(out[0], [0, 0, 0, 1, 2, 3])
    np.testing.assert_array_equal(out[1], [5, 5, 5, 5, 5, 5])
    assert np.isnan(out[2]).all()


def test_version1_scene_files_index_without_views(tmp_path):
    from search3d_rec.fleet import build_index
    from search3d_rec.scan import Mesh
    from search3d_rec.scenefile import load_scene, save_scene

    rng = np.random.default_rng(2)
    verts = rng.random((30, 3)).astype(np.float32)
    h = Hierarchy(
        np.repeat(np.arange(3), 10).astype(np.int32),
        np.repeat(np.arange(6), 5).astype(np.int32),
        np.repeat(np.arange(3), 2).astype(np.int32),
        3,
        object_features=_unit(rng.standard_normal((3, DIM))),
        segment_features=_unit(rng.standard_normal((6, DIM))),
    )
    save_scene(tmp_path / "v2.s3d", Mesh(verts, np.zeros((0, 3))), h, "demo", DIM, {}, {})
    with zipfile.ZipFile(tmp_path / "v2.s3d") as zin, zipfile.ZipFile(tmp_path / "old.s3d", "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "header.json":
                header = json.loads(data)
                header["version"] = 1
                data = json.dumps(header).encode()
            zout.writestr(item, data)
    old = load_scene(tmp_path / "old.s3d")
    assert old.format_version == 1 and old.views is None
    index = build_index([str(tmp_path / "old.s3d")], tmp_path / "i.index")
    assert (np.asarray(index.meta("objects")["view_frame"]) == -1).all()
    np.testing.assert_allclose(index.meta("objects")["box"][0], [*verts[:10].min(0), *verts[:10].max(0)])


def test_positioned_reads_equal_the_table_and_search_maps_nothing(tmp_path, monkeypatch):
    rng = np.random.default_rng(2)
    centres = _unit(rng.standard_normal((8, DIM)))
    parts = [_rows(rng, f"r{i}", 400, centres=centres) for i in range(4)]
    index = _index(tmp_path, parts, exact_below=0)
    feats, meta = np.asarray(index.features("segments")), np.asarray(index.meta("segments"))
    # unsorted, repeated, adjacent (one read) and far apart (separate reads) rows, first and last included
    rows = np.array([6399, 3, 4, 3, 0, 5000, 2, 6399, 1234])
    monkeypatch.setattr(store, "READ_GAP", 0)
    np.testing.assert_array_equal(index.feature_rows("segments", rows), feats[rows])
    monkeypatch.setattr(store, "READ_GAP", 10**9)
    np.testing.assert_array_equal(index.feature_rows("segments", rows), feats[rows])
    assert index.meta_rows("segments", rows).tobytes() == meta[rows].tobytes()
    assert index.feature_rows("segments", []).shape == (0, DIM)
    np.testing.assert_array_equal(index.parent_rows(), meta["parent_row"])
    with np.testing.assert_raises(IndexError):
        index.feature_rows("segments", [6400])
    # a search (ANN and exact, every mode and level) reads rows, it never maps a whole table
    text = _unit(centres[:3] + 0.5 * rng.standard_normal((3, DIM)))
    for folder_index in (
        FleetIndex.open(index.folder),
        FleetIndex(index.folder, {**index.manifest, "ann": {}}),
    ):
        monkeypatch.setattr(np, "memmap", None)  # any memory map would fail
        for mode in ("avg", "max", "segment"):
            for level in ("object", "segment"):
                res = FleetSearcher(folder_index, mode=mode).search_embeddings(text, list("abc"), level, 10)
                assert all(len(r.hits) == 10 for r in res)
        monkeypatch.undo()


def test_streamed_exact_search_equals_the_in_memory_one_and_reads_in_chunks(tmp_path, monkeypatch):
    from search3d_rec.fleet import search as fleet_search

    rng = np.random.default_rng(3)
    centres = _unit(rng.standard_normal((8, DIM)))
    parts = [_rows(rng, f"r{i}", 300, centres=centres) for i in range(3)]  # 900 objects, 3600 segments
    parts[1].segment_features[5:9] = parts[1].segment_features[4]  # equal scores: the tie rule is kept
    index = _index(tmp_path, parts, exact_below=10**9, ann=False)
    text = _unit(
        np.concatenate([centres[:3] + 0.5 * rng.standard_normal((3, DIM)), parts[1].segment_features[4:5]])
    )
    queries = list("abcd")
    searches = [(mode, level) for mode in ("avg", "max", "segment") for level in ("object", "segment")]
    in_memory = {
        s: FleetSearcher(index, mode=s[0]).search_embeddings(text, queries, s[1], 25) for s in searches
    }
    monkeypatch.setattr(fleet_search, "EXACT_CACHE_BYTES", 0)  # as if the tables were too large to hold
    monkeypatch.setattr(fleet_search, "STREAM_BYTES", 500 * DIM * 4)  # 500 rows a chunk: 8 segment chunks
    reads = []
    read_range = FleetIndex.read_range

    def spy(self, table, suffix, start, stop):
        out = read_range(self, table, suffix, start, stop)
        if suffix == ".f16":
            reads.append(len(out))
        return out

    monkeypatch.setattr(FleetIndex, "read_range", spy)
    for s in searches:
        streamed = FleetSearcher(FleetIndex.open(index.folder), mode=s[0]).search_embeddings(
            text, queries, s[1], 25
        )
        for m, g in zip(in_memory[s], streamed, strict=True):
            assert g.exact and m.target == g.target
            assert [(h.kind, h.recording, h.id) for h in g.hits] == [
                (h.kind, h.recording, h.id) for h in m.hits
            ]
            np.testing.assert_allclose(
                [h.score for h in g.hits],
                [h.score for h in m.hits],
                rtol=0,
                atol=1e-6,  # float32 rounding
            )
    assert reads and max(reads) <= 500  # never more than one chunk of features in memory


def test_a_grown_table_is_retrained_with_more_lists_and_a_crash_keeps_the_old_pair(tmp_path):
    rng = np.random.default_rng(3)
    centres = _unit(rng.standard_normal((8, DIM)))
    index = _index(tmp_path, [_rows(rng, "r0", 600, centres=centres)], exact_below=0)  # 2400 segments
    first = dict(index.manifest["ann"]["segments_avg"])
    assert first["trained_rows"] == 2400 and (index.folder / first["file"]).is_file()
    manifest = index.manifest
    for i in range(1, 5):  # 12 000 segments: 5x the rows it was trained on
        store.append_rows(
            index.folder, manifest, _rows(rng, f"r{i}", 600, centres=centres), f"r{i}.s3d", f"r{i}"
        )
    store.update_ann(index.folder, manifest)
    grown = manifest["ann"]["segments_avg"]
    assert grown["trained_rows"] == grown["rows"] == 12_000 and grown["nlist"] > first["nlist"]
    # the process dies before the manifest is replaced: the index on disk is the old one, whole
    before = FleetIndex.open(index.folder)
    assert before.manifest["ann"]["segments_avg"] == first and before.ann("segments_avg").ntotal == 2400
    text = _unit(centres[:3] + 0.5 * rng.standard_normal((3, DIM)))
    assert all(
        r.hits for r in FleetSearcher(before, mode="avg").search_embeddings(text, list("abc"), "segment", 5)
    )
    # committed: the superseded file goes, and the retrained index still finds the exact top 10
    store.write_manifest(index.folder, manifest)
    assert not (index.folder / first["file"]).exists()
    after = FleetIndex.open(index.folder)
    assert after.ann("segments_avg").ntotal == 12_000 and after.ann("segments_avg").nlist == grown["nlist"]
    exact = FleetSearcher(FleetIndex(after.folder, {**after.manifest, "ann": {}}), mode="avg")
    key = lambda h: (h.recording, h.id)  # noqa: E731
    recalls = [
        len({key(h) for h in e.hits} & {key(h) for h in a.hits}) / 10
        for e, a in zip(
            exact.search_embeddings(text, list("abc"), "segment", 10),
            FleetSearcher(after, mode="avg").search_embeddings(text, list("abc"), "segment", 10),
            strict=True,
        )
    ]
    assert np.mean(recalls) >= 0.9
