import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Mesh
from search3d_rec.segment_features.merging import merge_segments, neighbour_pairs, segment_members


def _grid(x0: float, n: int = 4, step: float = 0.01) -> np.ndarray:
    """An n×n patch of points in the z=0 plane starting at x0 (a stand-in segment)."""
    g = np.arange(n) * step
    xx, yy = np.meshgrid(g, g, indexing="ij")
    return np.stack([xx.ravel() + x0, yy.ravel(), np.zeros(n * n)], axis=1)


def _unit(*v: float) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _scene(starts, feats, objects=None, n=4):
    """Segments as point patches at the given x offsets (patch width (n-1)·1 cm)."""
    pts = [_grid(x, n) for x in starts]
    verts = np.concatenate(pts).astype(np.float32)
    seg_ids = np.repeat(np.arange(len(starts)), n * n).astype(np.int32)
    seg_obj = np.zeros(len(starts), np.int32) if objects is None else np.asarray(objects, np.int32)
    h = Hierarchy(
        object_ids=seg_obj[seg_ids],
        segment_ids=seg_ids,
        segment_object=seg_obj,
        num_objects=int(seg_obj.max()) + 1,
        segment_features=np.asarray(feats, dtype=np.float32),
    )
    return Mesh(verts, np.zeros((0, 3), np.int32)), h


# patches are 3 cm wide; starting 6 cm apart leaves a 3 cm gap (neighbours; the next but one is 9 cm
# away), 20 cm apart does not
NEAR, FAR = 0.06, 0.20


def test_adjacent_similar_segments_merge():
    mesh, h = _scene([0, NEAR], [_unit(1, 0.1, 0), _unit(1, 0, 0.1)])
    out, recs = merge_segments(mesh, h, threshold=0.13)
    assert out.num_segments == 1
    assert (out.segment_ids == 0).all()
    assert len(recs) == 1
    r = recs[0]
    assert (r.step, r.object_id, r.a, r.b, r.size_a, r.size_b) == (0, 0, 0, 1, 16, 16)
    assert r.distance == pytest.approx(0.03, abs=1e-6)
    assert r.cosine == pytest.approx(float(_unit(1, 0.1, 0) @ _unit(1, 0, 0.1)), abs=1e-6)
    np.testing.assert_allclose(r.centroid_a, [0.015, 0.015, 0], atol=1e-6)
    np.testing.assert_allclose(r.centroid_b, [NEAR + 0.015, 0.015, 0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(out.segment_features, axis=1), 1, atol=1e-6)


def test_far_similar_segments_do_not_merge():
    mesh, h = _scene([0, FAR], [_unit(1, 0, 0), _unit(1, 0, 0)])
    out, recs = merge_segments(mesh, h, threshold=0.13)
    assert recs == [] and out.num_segments == 2


def test_adjacent_dissimilar_segments_do_not_merge():
    mesh, h = _scene([0, NEAR], [_unit(1, 0, 0), _unit(0, 1, 0)])
    out, recs = merge_segments(mesh, h, threshold=0.13)
    assert recs == [] and out.num_segments == 2
    assert out.params["merging"]["neighbour_cosines"]["count"] == 1
    assert out.params["merging"]["neighbour_cosines"]["frac_above_threshold"] == 0


def test_segments_of_different_objects_never_merge():
    mesh, h = _scene([0, NEAR], [_unit(1, 0, 0), _unit(1, 0, 0)], objects=[0, 1])
    out, recs = merge_segments(mesh, h, threshold=0.13)
    assert recs == [] and out.num_segments == 2


def test_chain_merges_in_cosine_order():
    # 0 - 1 - 2 - 3 in a row; cos(2,3) > cos(0,1) > cos(1,2)
    f = [_unit(1, 0, 0), _unit(1, 0.3, 0), _unit(0.5, 1, 0), _unit(0.45, 1, 0)]
    mesh, h = _scene([0, NEAR, 2 * NEAR, 3 * NEAR], f)
    out, recs = merge_segments(mesh, h, threshold=0.13)
    assert [(r.a, r.b) for r in recs] == [(2, 3), (0, 1), (0, 2)]
    assert [r.step for r in recs] == [0, 1, 2]
    assert recs[0].cosine > recs[1].cosine
    # last merge: union {0,1} with union {2,3}; member-mean features, vertex counts add up
    m01 = _unit(*(f[0] + f[1]))
    m23 = _unit(*(f[2] + f[3]))
    assert recs[2].cosine == pytest.approx(float(m01 @ m23), abs=1e-6)
    assert (recs[2].size_a, recs[2].size_b) == (32, 32)
    np.testing.assert_allclose(out.segment_features[0], _unit(*sum(f)), atol=1e-6)
    assert out.num_segments == 1


def test_threshold_stops_merging_and_relabels_contiguously():
    f = [_unit(1, 0, 0), _unit(1, 0.2, 0), _unit(0, 1, 0), _unit(0, 1, 0.1), _unit(0, 0, 1)]
    mesh, h = _scene([0, NEAR, FAR, FAR + NEAR, 2 * FAR], f)
    out, recs = merge_segments(mesh, h, threshold=0.5)
    assert [(r.a, r.b) for r in recs] == [(2, 3), (0, 1)]
    assert out.params["merging"]["old_to_new"] == [0, 0, 1, 1, 2]
    np.testing.assert_array_equal(np.unique(out.segment_ids), [0, 1, 2])
    np.testing.assert_array_equal(out.segment_ids, np.repeat([0, 0, 1, 1, 2], 16))
    assert out.segment_features.shape == (3, 3)


def test_adjacency_union_rule():
    # 0 touches 1, 1 touches 2, 0 and 2 are far apart; after 0+1 merge, the union neighbours 2 at the
    # 1-2 distance although 0 alone never neighboured 2
    f = [_unit(1, 0, 0), _unit(1, 0.01, 0), _unit(1, 0.2, 0)]
    mesh, h = _scene([0, NEAR, 2 * NEAR + 0.01], f)
    pairs, dists = neighbour_pairs(mesh.vertices, segment_members(h.segment_ids, 3), h.segment_object, 0.07)
    assert pairs.tolist() == [[0, 1], [1, 2]]
    _, recs = merge_segments(mesh, h, threshold=0.13)
    assert [(r.a, r.b) for r in recs] == [(0, 1), (0, 2)]
    assert recs[1].distance == pytest.approx(dists[1])
    assert recs[1].size_a == 32


def test_vertex_weighted_rule():
    fa, fb = _unit(1, 0, 0), _unit(1, 1, 0)
    pts = np.concatenate([_grid(0, 4), _grid(NEAR, 2)]).astype(np.float32)  # 16 and 4 vertices
    seg = np.array([0] * 16 + [1] * 4, np.int32)
    h = Hierarchy(np.zeros(20, np.int32), seg, np.zeros(2, np.int32), 1,
                  segment_features=np.stack([fa, fb]).astype(np.float32))
    mesh = Mesh(pts, np.zeros((0, 3), np.int32))
    out, _ = merge_segments(mesh, h, 0.13, feature_rule="vertex_weighted")
    np.testing.assert_allclose(out.segment_features[0], _unit(*(16 * fa + 4 * fb)), atol=1e-6)
    out2, _ = merge_segments(mesh, h, 0.13)
    np.testing.assert_allclose(out2.segment_features[0], _unit(*(fa + fb)), atol=1e-6)


def test_on_merge_sees_labels_after_each_merge():
    f = [_unit(1, 0, 0), _unit(1, 0.3, 0), _unit(0.5, 1, 0), _unit(0.45, 1, 0)]
    mesh, h = _scene([0, NEAR, 2 * NEAR, 3 * NEAR], f)
    seen = []
    out, recs = merge_segments(mesh, h, 0.13, on_merge=lambda r, ids: seen.append((r.step, ids)))
    assert [s for s, _ in seen] == [0, 1, 2]
    np.testing.assert_array_equal(np.unique(seen[0][1]), [0, 1, 2])
    np.testing.assert_array_equal(np.unique(seen[1][1]), [0, 2])
    np.testing.assert_array_equal(seen[2][1], 0)


def test_deterministic_tie_break():
    f = [_unit(1, 0, 0)] * 3
    mesh, h = _scene([0, NEAR, 2 * NEAR], f)
    _, recs = merge_segments(mesh, h, 0.13)
    assert [(r.a, r.b) for r in recs] == [(0, 1), (0, 2)]


def test_many_segments_records_consistent():
    rng = np.random.default_rng(0)
    k = 200
    starts = np.arange(k) * NEAR
    base = rng.normal(size=(1, 16))
    feats = base + 0.8 * rng.normal(size=(k, 16))
    mesh, h = _scene(starts, feats / np.linalg.norm(feats, axis=1, keepdims=True), objects=np.arange(k) // 50)
    out, recs = merge_segments(mesh, h, 0.3)
    assert out.num_segments == k - len(recs)
    assert all(r.a < r.b and r.cosine > 0.3 and r.distance < 0.07 for r in recs)
    assert all(r.object_id == r.a // 50 == r.b // 50 for r in recs)
    assert len({r.b for r in recs}) == len(recs)  # a segment is merged away once
    counts = np.bincount(out.segment_ids)
    assert counts.sum() == 16 * k and (counts > 0).all()
    # each object's segments stay numbered object by object
    assert (np.diff(out.segment_object) >= 0).all()


def test_bad_input():
    mesh, h = _scene([0, NEAR], [_unit(1, 0, 0)] * 2)
    with pytest.raises(InputError, match="feature rule"):
        merge_segments(mesh, h, 0.13, feature_rule="median")
    h.segment_features = None
    with pytest.raises(InputError, match="segment features"):
        merge_segments(mesh, h, 0.13)
