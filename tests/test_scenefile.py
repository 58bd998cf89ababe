import json
import zipfile

import numpy as np
import pytest

from search3d_rec import scenefile
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.retrieval import search
from search3d_rec.scan import Mesh
from search3d_rec.scenefile import check_encoder, load_scene, save_scene
from search3d_rec.segment_features.merging import MergeRecord


def _unit_rows(rng, n, d):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _scene(rng=None, d=32):
    rng = rng or np.random.default_rng(0)
    n = 60
    mesh = Mesh(rng.random((n, 3)).astype(np.float32), rng.integers(0, n, (40, 3)), rng.integers(0, 255, (n, 3)))
    obj = np.repeat([0, 1, 2, -1], 15).astype(np.int32)
    seg = np.repeat([0, 1, 2, 3, 4, -1], 10).astype(np.int32)
    obj_f = _unit_rows(rng, 3, d)
    obj_f[2] = 0  # an object never seen
    h = Hierarchy(obj, seg, np.array([0, 0, 1, 1, 2], np.int32), 3, np.array([0.9, 0.5, 0.1], np.float32),
                  obj_f, _unit_rows(rng, 5, d), params={"merging": {"threshold": 0.13, "old_to_new": [0, 1]}},
                  segment_ids_raw=np.repeat(np.arange(12), 5).astype(np.int32))
    merges = [MergeRecord(0, 1, 2, 5, 0.012, 0.8, 10, 4, np.array([0.1, 0.2, 0.3]), np.array([1.0, 2, 3]))]
    return mesh, h, merges


PROV = {"input": "synthetic:small?seed=1", "loader": "synthetic", "frames": 12, "written_at": "fixed"}


def test_round_trip(tmp_path):
    mesh, h, merges = _scene()
    path = tmp_path / "scene.s3d"
    params = {"merge_threshold_used": 0.13, "search_mode": "avg", "np": np.float32(0.5)}
    save_scene(path, mesh, h, "demo", 32, params, PROV, merges)
    sc = load_scene(path)
    np.testing.assert_array_equal(sc.mesh.vertices, mesh.vertices)
    np.testing.assert_array_equal(sc.mesh.faces, mesh.faces)
    np.testing.assert_array_equal(sc.mesh.colors, mesh.colors)
    for name in ("object_ids", "segment_ids", "segment_object", "object_scores", "segment_ids_raw"):
        np.testing.assert_array_equal(getattr(sc.hierarchy, name), getattr(h, name))
    assert sc.hierarchy.num_objects == 3
    for name in ("object_features", "segment_features"):
        got = getattr(sc.hierarchy, name)
        assert got.dtype == np.float32
        np.testing.assert_allclose(got, getattr(h, name), atol=2e-3)
    np.testing.assert_allclose(np.linalg.norm(sc.hierarchy.segment_features, axis=1), 1, atol=1e-6)
    assert not sc.hierarchy.object_features[2].any()  # zero stays zero
    assert (sc.encoder_name, sc.encoder_dim) == ("demo", 32)
    assert sc.params == {"merge_threshold_used": 0.13, "search_mode": "avg", "np": 0.5}
    assert sc.hierarchy.params == h.params
    assert sc.provenance["input"] == "synthetic:small?seed=1" and sc.provenance["frames"] == 12
    assert "tool_version" in sc.provenance
    (m,) = sc.merges
    assert (m.step, m.object_id, m.a, m.b, m.size_a, m.size_b) == (0, 1, 2, 5, 10, 4)
    assert (m.distance, m.cosine) == (0.012, 0.8)
    np.testing.assert_array_equal(m.centroid_b, [1, 2, 3])
    # querying the loaded scene gives the same ranking as the original
    t = _unit_rows(np.random.default_rng(3), 2, 32)
    a = search(h, t, ["x of y", "z"])
    b = search(sc.hierarchy, t, ["x of y", "z"])
    assert [[x.id for x in r.hits] for r in a] == [[x.id for x in r.hits] for r in b]


def test_same_content_same_bytes(tmp_path):
    mesh, h, merges = _scene()
    save_scene(tmp_path / "a.s3d", mesh, h, "demo", 32, {}, PROV, merges)
    save_scene(tmp_path / "b.s3d", mesh, h, "demo", 32, {}, PROV, merges)
    assert (tmp_path / "a.s3d").read_bytes() == (tmp_path / "b.s3d").read_bytes()


def test_optional_parts_absent(tmp_path):
    mesh, h, _ = _scene()
    h.segment_features = None
    h.object_scores = None
    mesh.colors = None
    save_scene(tmp_path / "s.s3d", mesh, h, "demo", 32, {}, {})
    sc = load_scene(tmp_path / "s.s3d")
    assert sc.merges is None and sc.hierarchy.segment_features is None
    assert sc.hierarchy.object_scores is None and sc.mesh.colors is None


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    mesh, h, merges = _scene()
    path = tmp_path / "scene.s3d"
    calls = []

    def failing_write(buf, arr, allow_pickle=False):
        calls.append(arr.shape)
        if len(calls) == 3:
            raise OSError("disk full")
        np.save(buf, arr)

    monkeypatch.setattr(scenefile.np.lib.format, "write_array", failing_write)
    with pytest.raises(OSError, match="disk full"):
        save_scene(path, mesh, h, "demo", 32, {}, PROV, merges)
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_keeps_old_file_on_error(tmp_path):
    mesh, h, merges = _scene()
    path = tmp_path / "scene.s3d"
    save_scene(path, mesh, h, "demo", 32, {}, PROV)
    before = path.read_bytes()
    with pytest.raises(InputError, match="cannot be saved"):
        save_scene(path, mesh, h, "demo", 32, {"bad": object()}, PROV)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["scene.s3d"]


def test_inconsistent_scene_refused_on_save(tmp_path):
    mesh, h, _ = _scene()
    with pytest.raises(InputError, match="features has shape"):
        save_scene(tmp_path / "s.s3d", mesh, h, "demo", 16, {}, {})
    with pytest.raises(InputError, match="does not exist"):
        save_scene(tmp_path / "no" / "s.s3d", mesh, h, "demo", 32, {}, {})


def _rewrite_header(src, dst, **changes):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "header.json":
                header = json.loads(data)
                header.update(changes)
                data = json.dumps(header).encode()
            zout.writestr(item, data)


def test_newer_version_refused(tmp_path):
    mesh, h, _ = _scene()
    save_scene(tmp_path / "s.s3d", mesh, h, "demo", 32, {}, {})
    _rewrite_header(tmp_path / "s.s3d", tmp_path / "new.s3d", version=scenefile.FORMAT_VERSION + 1)
    newer = scenefile.FORMAT_VERSION + 1
    with pytest.raises(InputError, match=rf"newer search3d-rec \(format v{newer}\); upgrade"):
        load_scene(tmp_path / "new.s3d")


def test_not_a_scene_file(tmp_path):
    junk = tmp_path / "junk.s3d"
    junk.write_bytes(b"hello")
    with pytest.raises(InputError, match="junk.s3d: not a search3d-rec scene"):
        load_scene(junk)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as zf:
        zf.writestr("a.txt", "x")
    with pytest.raises(InputError, match="other.zip: not a search3d-rec scene"):
        load_scene(other)
    with pytest.raises(InputError, match="not found"):
        load_scene(tmp_path / "missing.s3d")


def test_corrupt_arrays(tmp_path):
    mesh, h, _ = _scene()
    save_scene(tmp_path / "s.s3d", mesh, h, "demo", 32, {}, {})
    _rewrite_header(tmp_path / "s.s3d", tmp_path / "bad.s3d", num_objects=7)
    with pytest.raises(InputError, match="bad.s3d: corrupt"):
        load_scene(tmp_path / "bad.s3d")
    truncated = tmp_path / "cut.s3d"
    truncated.write_bytes((tmp_path / "s.s3d").read_bytes()[:500])
    with pytest.raises(InputError, match="cut.s3d"):
        load_scene(truncated)


class _Enc:
    def __init__(self, name, dim):
        self.name, self.dim = name, dim


def test_check_encoder(tmp_path):
    mesh, h, _ = _scene()
    save_scene(tmp_path / "s.s3d", mesh, h, "siglip", 32, {}, {})
    sc = load_scene(tmp_path / "s.s3d")
    check_encoder(sc, _Enc("siglip", 32))
    with pytest.raises(InputError, match="scene built with siglip.*query with --encoder siglip"):
        check_encoder(sc, _Enc("demo", 32))
    with pytest.raises(InputError, match="dim 32"):
        check_encoder(sc, _Enc("siglip", 64))


def _majority(labels: np.ndarray, groups: np.ndarray, count: int) -> np.ndarray:
    """Most frequent label (≥ 0) per group id 0..count-1."""
    out = np.full(count, -1)
    for g in range(count):
        vals = labels[groups == g]
        vals = vals[vals >= 0]
        if vals.size:
            out[g] = np.bincount(vals).argmax()
    return out


def test_synthetic_scene_end_to_end(tmp_path):
    """Synthetic room → GT objects → segments → part-like features → merging → scene file → search."""
    from loaders.registry import open_scan
    from search3d_rec.hierarchy import build_hierarchy
    from search3d_rec.objects.masks import gt_objects
    from search3d_rec.segment_features.merging import merge_segments

    scan = open_scan("synthetic:small?seed=1&frames=2")
    mesh, gt = scan.mesh, scan.gt
    h = build_hierarchy(mesh, gt_objects(gt, mesh.num_vertices))
    S = h.num_segments
    # stand-in features: one random direction per part class (segments) and per object class (objects)
    rng = np.random.default_rng(0)
    d = 256
    part_vec = _unit_rows(rng, len(gt.part_labels), d)
    obj_vec = _unit_rows(rng, len(gt.object_labels), d)
    seg_part = _majority(gt.part_instance, h.segment_ids, S)
    seg_class = np.array([gt.part_class[gt.part_instance == p][0] for p in seg_part])
    h.segment_features = part_vec[seg_class] + 0.05 * rng.normal(size=(S, d)).astype(np.float32)
    obj_class = _majority(gt.object_class, h.object_ids, h.num_objects)
    h.object_features = obj_vec[obj_class]

    merged, recs = merge_segments(mesh, h, threshold=0.5)
    assert recs and merged.num_segments == S - len(recs)
    old_to_new = np.array(merged.params["merging"]["old_to_new"])
    for new in range(merged.num_segments):  # a merged segment covers one part class of one object
        assert np.unique(seg_class[old_to_new == new]).size == 1
    np.testing.assert_array_equal(merged.segment_ids, np.where(h.segment_ids >= 0, old_to_new[h.segment_ids], -1))
    assert all(r.cosine > 0.5 and r.distance < 0.07 for r in recs)

    path = tmp_path / "room.s3d"
    prov = {"input": scan.source, "loader": scan.loader, "frames": len(scan)}
    save_scene(path, mesh, merged, "stand-in", d, merged.params, prov, recs)
    scene = load_scene(path)
    check_encoder(scene, _Enc("stand-in", d))
    assert len(scene.merges) == len(recs) and scene.params["merging"]["threshold"] == 0.5

    # query the largest object part, "<part> of the <object>", with its stand-in text embedding
    parts = gt.part_instance[gt.object_instance >= 0]
    target = int(np.bincount(parts[parts >= 0]).argmax())
    obj_name, part_name = gt.part_name_of(target)
    text = (obj_vec[gt.object_labels.index(obj_name)] + part_vec[gt.part_labels.index(part_name)])[None]
    query = f"{part_name} of the {obj_name}"
    (res,) = search(scene.hierarchy, text, [query])
    assert res.target == "segment"
    best = res.hits[0]
    members = np.flatnonzero(old_to_new == best.id)
    assert gt.part_name_of(int(seg_part[members[0]])) == (obj_name, part_name)
    assert gt.object_labels[obj_class[best.object_id]] == obj_name
    (again,) = search(merged, text, [query])
    assert [x.id for x in again.hits] == [x.id for x in res.hits]
