"""The object → segment tree: invariants, stable ids, save/load, and quality on a small synthetic room."""

import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.eval.proposals import object_scores
from search3d_rec.hierarchy import Hierarchy, build_hierarchy, load_hierarchy, part_scores, save_hierarchy
from search3d_rec.objects import propose_objects
from search3d_rec.objects.proposals import ObjectProposals

make_scene = pytest.importorskip("loaders.synthetic").make_scene


@pytest.fixture(scope="module")
def room():
    return make_scene("small", seed=1, frames=2)


@pytest.fixture(scope="module")
def geometric(room):
    return propose_objects(room.mesh, "geometric", seed=1)


@pytest.fixture(scope="module")
def tree(room, geometric) -> Hierarchy:
    return build_hierarchy(room.mesh, geometric)


def test_objects_on_a_small_synthetic_room(room, geometric):
    recall, precision = object_scores(room.gt.object_instance, geometric)
    assert recall >= 0.8 and precision >= 0.7, (recall, precision)


def test_segments_are_pure_parts(room, tree):
    purity, per_part = part_scores(room.gt.part_instance, tree)
    assert purity >= 0.9, purity
    assert 1.0 <= per_part < 6.0, per_part


def test_tree_invariants(room, geometric, tree):
    n = room.mesh.num_vertices
    assert tree.object_ids.shape == tree.segment_ids.shape == (n,)
    assert tree.object_ids.dtype == tree.segment_ids.dtype == np.int32
    assert tree.num_objects == len(geometric)
    # objects in proposal order
    for o, mask in enumerate(geometric.masks):
        assert np.array_equal(tree.object_vertices(o), mask)
    # every object vertex has a segment, nothing else has one
    assert np.array_equal(tree.object_ids >= 0, tree.segment_ids >= 0)
    # every segment inside exactly one object, ids contiguous
    assert set(np.unique(tree.segment_ids[tree.segment_ids >= 0])) == set(range(tree.num_segments))
    for s in range(tree.num_segments):
        owners = np.unique(tree.object_ids[tree.segment_vertices(s)])
        assert owners.tolist() == [tree.segment_object[s]]
    # segments numbered object by object, by their smallest vertex within an object
    assert np.all(np.diff(tree.segment_object) >= 0)
    for o in range(tree.num_objects):
        segs = tree.segments_of(o)
        firsts = [tree.segment_vertices(s)[0] for s in segs]
        assert firsts == sorted(firsts)
    # the clean-up left no segment under 30 vertices, and it only merged raw segments
    assert tree.segment_sizes().min() >= 30
    raw = tree.segment_ids_raw
    assert raw is not None and raw.max() + 1 >= tree.num_segments
    for r in np.unique(raw[raw >= 0])[:200]:
        assert len(np.unique(tree.segment_ids[raw == r])) == 1 or np.sum(raw == r) < 30
    assert (
        tree.params["k"] == 0.05 and tree.params["min_vertices"] == 100 and tree.params["cleanup_min"] == 30
    )
    assert len(tree.object_masks()) == tree.num_objects
    assert sum(len(m) for m in tree.segment_masks()) == int((tree.segment_ids >= 0).sum())


def test_build_is_deterministic(room, geometric, tree):
    again = build_hierarchy(room.mesh, geometric)
    assert np.array_equal(again.segment_ids, tree.segment_ids)


def test_gt_objects_and_tiny_objects(room):
    props = propose_objects(room.mesh, "gt", gt=room.gt)
    tiny = ObjectProposals(props.masks + [np.array([0, 1, 2])], None, "test")
    h = build_hierarchy(room.mesh, tiny, keep_raw=False)
    assert h.segment_ids_raw is None
    last = h.num_objects - 1
    assert len(h.segments_of(last)) == 1  # an object without faces still gets one segment
    assert h.params["object_backend"] == "test"


def test_overlapping_proposals_are_refused(room):
    with pytest.raises(InputError, match="overlaps"):
        build_hierarchy(room.mesh, ObjectProposals([np.arange(10), np.arange(5, 20)], None, "test"))


def test_save_and_load_round_trip(tmp_path, tree):
    rng = np.random.default_rng(0)
    f = rng.normal(size=(tree.num_segments, 8)).astype(np.float32)
    tree.segment_features = f / np.linalg.norm(f, axis=1, keepdims=True)
    tree.object_scores = np.linspace(0, 1, tree.num_objects).astype(np.float32)
    path = save_hierarchy(tmp_path / "scene.npz", tree)
    assert not list(tmp_path.glob("*.tmp"))
    back = load_hierarchy(path)
    for name in ("object_ids", "segment_ids", "segment_object", "segment_ids_raw"):
        assert np.array_equal(getattr(back, name), getattr(tree, name)), name
    assert back.num_objects == tree.num_objects and back.params == tree.params
    assert back.object_features is None
    assert back.segment_features.dtype == np.float32
    assert np.allclose(back.segment_features, tree.segment_features, atol=2e-3)
    assert np.allclose(back.object_scores, tree.object_scores)
    tree.segment_features = None


def test_load_rejects_other_files(tmp_path):
    (tmp_path / "x.npz").write_text("not a zip")
    with pytest.raises(InputError, match="hierarchy"):
        load_hierarchy(tmp_path / "x.npz")
    np.savez(tmp_path / "y.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="hierarchy"):
        load_hierarchy(tmp_path / "y.npz")
