import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.retrieval import (
    ZERO_FEATURE_SCORE,
    Searcher,
    auto_level,
    search,
    search_texts,
    top_indices,
)


def _h(obj_f, seg_f, seg_obj) -> Hierarchy:
    seg_obj = np.asarray(seg_obj, np.int32)
    seg_ids = np.arange(len(seg_obj), dtype=np.int32)
    return Hierarchy(
        object_ids=seg_obj.copy(),
        segment_ids=seg_ids,
        segment_object=seg_obj,
        num_objects=len(obj_f),
        object_features=np.asarray(obj_f, np.float32),
        segment_features=None if seg_f is None else np.asarray(seg_f, np.float32),
    )


# 2 objects in 3-d; object 0 has segments 0, 1; object 1 has segment 2
OBJ = [[1, 0, 0], [0, 1, 0]]
SEG = [[0, 0, 1], [0.6, 0.8, 0], [0.8, 0, 0.6]]
H = _h(OBJ, SEG, [0, 0, 1])


def test_avg_and_max_by_hand():
    t = np.array([[0.6, 0.0, 0.8]], np.float32)
    (r,) = search(H, t, ["q"], target="segment", mode="avg")
    # cos(t,obj) = [0.6, 0]; cos(t,seg) = [0.8, 0.36, 0.96]
    np.testing.assert_allclose(r.object_scores, [0.6, 0.0], atol=1e-6)
    np.testing.assert_allclose(r.segment_scores, [(0.6 + 0.8) / 2, (0.6 + 0.36) / 2, (0 + 0.96) / 2], atol=1e-6)
    assert [h.id for h in r.hits] == [0, 1, 2]
    (m,) = search(H, t, ["q"], target="segment", mode="max")
    np.testing.assert_allclose(m.segment_scores, [0.8, 0.6, 0.96], atol=1e-6)
    assert [h.id for h in m.hits] == [2, 0, 1]
    assert m.hits[0].object_id == 1 and m.hits[0].kind == "segment" and m.hits[0].rank == 0
    (g,) = search(H, t, ["q"], target="segment", mode="segment")  # the segment's own cosine
    np.testing.assert_allclose(g.segment_scores, [0.8, 0.36, 0.96], atol=1e-6)
    assert [h.id for h in g.hits] == [2, 0, 1]


def test_object_level_and_labels():
    t = np.array([[0.1, 1.0, 0.0]], np.float32)
    (r,) = search(H, t, ["sofa"], target="object", top=1)
    assert r.target == "object" and r.segment_scores is None
    assert len(r.hits) == 1
    hit = r.hits[0]
    assert (hit.kind, hit.id, hit.object_id) == ("object", 1, 1)
    assert hit.score == pytest.approx(1 / np.sqrt(1.01), abs=1e-6)
    assert hit.label == f"sofa · {hit.score:.2f}"


def test_inputs_are_normalised_defensively():
    h = _h(np.array(OBJ) * 5.0, np.array(SEG) * 0.1, [0, 0, 1])
    t = np.array([[3.0, 0.0, 4.0]], np.float32)
    a = search(h, t, ["q"], target="segment")[0]
    b = search(H, t / 5, ["q"], target="segment")[0]
    np.testing.assert_allclose(a.segment_scores, b.segment_scores, atol=1e-6)


def test_zero_features_rank_last():
    h = _h([[1, 0, 0], [0, 0, 0]], [[1, 0, 0], [0, 0, 0], [0, 1, 0]], [0, 0, 1])
    t = np.array([[0.0, 0.0, 1.0]], np.float32)  # orthogonal to every real feature
    (r,) = search(h, t, ["q"], target="segment")
    np.testing.assert_allclose(r.object_scores, [0.0, ZERO_FEATURE_SCORE])
    np.testing.assert_allclose(r.segment_scores, [0.0, -0.5, -0.5])
    assert [x.id for x in r.hits] == [0, 1, 2]  # equal scores: lower id first


def test_batch_equals_one_by_one_and_auto_rule():
    rng = np.random.default_rng(1)
    h = _h(rng.normal(size=(7, 16)), rng.normal(size=(40, 16)), rng.integers(0, 7, 40))
    qs = ["seat of the chair", "wooden", "door of the cabinet", "lamp"]
    t = rng.normal(size=(4, 16)).astype(np.float32)
    batch = search(h, t, qs, top=5)
    assert [r.target for r in batch] == ["segment", "segment", "segment", "object"]
    for i, q in enumerate(qs):
        (one,) = search(h, t[i : i + 1], [q], top=5)
        assert one.target == batch[i].target
        np.testing.assert_allclose(one.object_scores, batch[i].object_scores, atol=1e-6)
        if one.segment_scores is not None:
            np.testing.assert_allclose(one.segment_scores, batch[i].segment_scores, atol=1e-6)
        assert [x.id for x in one.hits] == [x.id for x in batch[i].hits]
    # ranking is the sorted scores
    seg = batch[0].segment_scores
    assert [x.id for x in batch[0].hits] == list(np.argsort(-seg, kind="stable")[:5])
    assert all(x.object_id == h.segment_object[x.id] for x in batch[0].hits)


def test_auto_without_segment_features_is_object_level():
    h = _h(OBJ, None, [0, 0, 1])
    (r,) = search(h, np.ones((1, 3)), ["seat of the chair"])
    assert r.target == "object"
    with pytest.raises(InputError, match="no segment features"):
        search(h, np.ones((1, 3)), ["x"], target="segment")


def test_custom_classifier():
    (r,) = search(H, np.ones((1, 3)), ["x"], classify=lambda q: "segment")
    assert r.target == "segment"


def test_auto_level():
    assert auto_level("Seat of the chair") == "segment"
    assert auto_level("offset lamp") == "object"
    assert auto_level("wooden") == "segment" and auto_level("a Black leather armchair") == "segment"
    assert auto_level("chair") == "object"


def test_top_indices_ties_and_bounds():
    s = np.array([0.5, 0.9, 0.5, 0.5, 0.1], np.float32)
    assert top_indices(s, 3).tolist() == [1, 0, 2]
    assert top_indices(s, 10).tolist() == [1, 0, 2, 3, 4]


def test_bad_arguments():
    t = np.ones((1, 3), np.float32)
    with pytest.raises(InputError, match="dim 4"):
        search(H, np.ones((1, 4)), ["q"])
    with pytest.raises(InputError, match="level"):
        search(H, t, ["q"], target="part")
    with pytest.raises(InputError, match="avg, max or segment"):
        search(H, t, ["q"], mode="mean")
    with pytest.raises(InputError, match="one per query"):
        search(H, t, ["q", "r"])


class _FakeEncoder:
    name, dim, merge_threshold = "fake", 3, 0.13

    def __init__(self):
        self.calls: list[list[str]] = []

    def check_query(self, q):
        if not q.strip():
            raise InputError("empty")

    def encode_texts(self, texts):
        self.calls.append(list(texts))
        table = {"chair": [1, 0, 0], "seat of the chair": [0, 0, 1], "table": [0, 1, 0]}
        return np.array([table[t] for t in texts], np.float32)


def test_searcher_caches_text_embeddings():
    enc = _FakeEncoder()
    s = Searcher(H, enc, top=2)
    r1 = s.search(["chair", "seat of the chair"])
    r2 = s.search(["seat of the chair", "table", "chair"])
    assert enc.calls == [["chair", "seat of the chair"], ["table"]]
    assert r1[0].target == "object" and r1[0].hits[0].id == 0
    assert r1[1].target == "segment" and r1[1].hits[0].id == 0  # cos 1 with segment 0, parent 0
    assert r1[1].hits[0].label == "seat of the chair · 0.50"
    np.testing.assert_allclose(r2[0].segment_scores, r1[1].segment_scores)
    assert search_texts(H, enc, ["table"])[0].hits[0].id == 1
    with pytest.raises(InputError):
        s.search([" "])


def test_searcher_rejects_other_dim():
    enc = _FakeEncoder()
    enc.dim = 8
    with pytest.raises(InputError, match="dim 8"):
        Searcher(H, enc)
