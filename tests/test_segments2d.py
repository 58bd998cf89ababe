
"""2D segment backends: label-map rules, the graph segmenter, SAM error paths."""

import importlib.util
import os

import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.segment_features.segments2d import (
    GraphSegmenter,
    depth_normals,
    finalize_labels,
    get_segmenter,
    paint_masks,
    region_purity,
)

H, W = 120, 160
K = np.array([[150.0, 0, 80.0], [0, 150.0, 60.0], [0, 0, 1]])


def check_label_map(labels, min_area=75):
    """Non-overlapping by construction (one label per pixel); contiguous 1..R; no region below min_area."""
    assert labels.dtype == np.int32 and labels.shape == (H, W)
    ids, counts = np.unique(labels, return_counts=True)
    regions = ids[ids > 0]
    assert regions.tolist() == list(range(1, len(regions) + 1))
    assert (counts[ids > 0] >= min_area).all()


def two_colour_scene(rng):
    """Left half red, right half blue; a box in front of the red half (same red, 0.5 m closer)."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:, : W // 2] = (190, 40, 40)
    img[:, W // 2 :] = (40, 60, 190)
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    depth = np.full((H, W), 2.5, np.float32)
    depth[30:90, 20:60] = 2.0
    return img, depth


def test_paint_masks_smaller_overwrite_larger():
    big = np.zeros((H, W), bool)
    big[:, :100] = True
    small = np.zeros((H, W), bool)
    small[10:30, 10:30] = True  # 400 px inside big
    tiny = np.zeros((H, W), bool)
    tiny[50:55, 120:130] = True  # 50 px: dropped
    labels = paint_masks([small, tiny, big], (H, W))
    check_label_map(labels)
    assert labels.max() == 2
    assert len(np.unique(labels[small])) == 1 and labels[small][0] != labels[0, 50]
    assert (labels[big & ~small] == labels[0, 50]).all()
    assert (labels[tiny] == 0).all()


def test_paint_masks_drops_overwritten_remainder():
    a = np.zeros((H, W), bool)
    a[:10, :10] = True  # 100 px, almost fully covered by b
    b = np.zeros((H, W), bool)
    b[:10, :9] = True  # 90 px painted over a: a keeps 10 px < 75
    labels = paint_masks([a, b], (H, W))
    check_label_map(labels)
    assert labels.max() == 1 and (labels[b] == 1).all() and (labels[a & ~b] == 0).all()


def test_empty_result_becomes_whole_image():
    labels = finalize_labels(np.zeros((H, W), np.int32))
    assert (labels == 1).all()
    assert (paint_masks([], (H, W)) == 1).all()


def test_finalize_relabels_contiguously():
    lab = np.zeros((H, W), np.int64)
    lab[:50] = 7
    lab[50:] = 3
    lab[0, 0] = 99  # 1 px: dropped
    out = finalize_labels(lab)
    assert out[1, 0] == 1 and out[60, 0] == 2 and out[0, 0] == 0


def test_depth_normals_of_a_plane():
    depth = np.full((H, W), 2.0, np.float32)
    depth[50, 50] = 0  # a hole: it and its 4-neighbours have no normal
    n, ok = depth_normals(depth, K)
    assert not ok[50, 50] and not ok[49, 50] and not ok[50, 51] and ok[48, 50]
    assert ok.sum() == H * W - 5  # the image border uses one-sided differences
    assert np.allclose(np.abs(n[ok][:, 2]), 1.0, atol=1e-5)


def test_graph_segmenter_separates_colour_and_depth():
    img, depth = two_colour_scene(np.random.default_rng(0))
    labels = GraphSegmenter()(img, depth, K)
    check_label_map(labels)
    left, right, box = labels[5, 5], labels[5, W - 5], labels[60, 40]
    assert len({left, right, box}) == 3 and 0 not in (left, right, box)
    # same colour as its background: only the depth jump separates the box
    assert labels[60, 40] != labels[60, 70]
    # without depth the same-coloured box merges into the red half
    flat = GraphSegmenter()(img)
    assert flat[60, 40] == flat[5, 5] and flat[5, 5] != flat[5, W - 5]


def test_graph_segmenter_crease():
    # one colour everywhere; two planes at ±45° meet in a vertical crease in the middle column
    img = np.full((H, W, 3), 128, np.uint8)
    x = (np.arange(W, dtype=np.float32) - 80) / 150
    z = 2.0 / (1.0 + np.abs(x))  # planes z = 2 - |X|: a ridge pointing at the camera
    depth = np.broadcast_to(z[None, :], (H, W)).astype(np.float32)
    labels = GraphSegmenter()(img, depth, K)
    check_label_map(labels)
    assert labels[60, 40] != labels[60, 120]
    assert GraphSegmenter(normal_weight=0)(img, depth, K).max() == 1  # the normals make the difference


def test_graph_segmenter_deterministic_and_bad_input():
    img, depth = two_colour_scene(np.random.default_rng(1))
    seg = get_segmenter("default")
    assert np.array_equal(seg(img, depth, K), seg(img, depth, K))
    with pytest.raises(InputError):
        seg(img[..., 0], depth, K)
    with pytest.raises(InputError):
        seg(img, depth[:10], K)


def test_segmenter_specs_and_sam_errors(tmp_path):
    with pytest.raises(InputError, match="unknown 2D segmenter"):
        get_segmenter("felzen")
    with pytest.raises(InputError, match="checkpoint path"):
        get_segmenter("sam:")
    with pytest.raises(InputError, match="not found"):
        get_segmenter(f"sam:{tmp_path / 'missing.pth'}")
    ckpt = tmp_path / "sam_vit_b_01ec64.pth"
    ckpt.write_bytes(b"not a checkpoint")
    if importlib.util.find_spec("segment_anything") is None:
        with pytest.raises(InputError, match="pip install segment-anything"):
            get_segmenter(f"sam:{ckpt}")
    ckpt2 = tmp_path / "sam2.1_hiera_large.pt"
    ckpt2.write_bytes(b"x")
    if importlib.util.find_spec("sam2") is None:
        with pytest.raises(InputError, match="pip install sam2"):
            get_segmenter(f"sam:{ckpt2}")


@pytest.mark.skipif(
    importlib.util.find_spec("segment_anything") is None, reason="segment-anything not installed"
)
def test_sam_real_checkpoint():
    import os

    ckpt = os.environ.get("S3D_SAM_CKPT")
    if not ckpt or not os.path.isfile(ckpt):
        pytest.skip("set S3D_SAM_CKPT to a SAM checkpoint to run this test")
    img, depth = two_colour_scene(np.random.default_rng(0))
    labels = get_segmenter(f"sam:{ckpt}")(img, depth, K)
    check_label_map(labels)


def test_region_purity():
    labels = np.array([[1, 1, 2, 2], [1, 1, 2, 0]])
    gt = np.array([[5, 5, 7, 8], [5, 6, 7, 9]])
    mean, weighted = region_purity(labels, gt)
    assert mean == pytest.approx((3 / 4 + 2 / 3) / 2) and weighted == pytest.approx(5 / 7)


@pytest.fixture(scope="module")
def room():
    synthetic = pytest.importorskip("loaders.synthetic")
    return synthetic.make_scene("small", seed=2, frames=12)


def test_graph_segmenter_purity_on_synthetic_room(room):
    seg = get_segmenter("default")
    weighted = []
    for i in (1, 6, 11):
        color, depth = room.render(i)
        lab = room.render_labels(i)
        labels = seg(color, depth, room.K)
        ids, counts = np.unique(labels, return_counts=True)
        assert (counts[ids > 0] >= 75).all() and ids.max() == len(ids[ids > 0])
        # parts of objects, structure surfaces by class; pixels with no hit ignored
        key = np.where(lab["part_instance"] >= 0, lab["part_instance"], -2 - lab["object_class"])
        key[lab["face"] < 0] = -1
        weighted.append(region_purity(labels, key)[1])
        assert 5 <= labels.max() <= 400
    assert np.mean(weighted) > 0.9


def test_compiled_depth_normals_equal_the_array_formula():
    """`depth_normals` (one compiled pass) is bit-identical to central differences written with arrays."""
    from search3d_rec.segment_features.segments2d import depth_normals

    rng = np.random.default_rng(0)
    H, W = 60, 80
    K = np.array([[70.0, 0, 39.5], [0, 70.0, 29.5], [0, 0, 1]])
    ys, xs = np.mgrid[0:H, 0:W]
    depth = (2.0 + 0.01 * xs + 0.3 * np.sin(ys / 7.0) + rng.normal(0, 1e-3, (H, W))).astype(np.float32)
    depth[10:20, 30:45] = 0  # a hole
    depth[40:, 50:] += 0.5  # a depth step
    u = (np.arange(W, dtype=np.float32) - K[0, 2]) / K[0, 0]
    v = (np.arange(H, dtype=np.float32) - K[1, 2]) / K[1, 1]
    P = np.stack([u[None, :] * depth, v[:, None] * depth, depth], axis=-1)
    pad = np.pad(P, ((1, 1), (1, 1), (0, 0)), mode="edge")
    dpad = np.pad(depth, 1, mode="edge")
    n = np.cross(pad[1:-1, 2:] - pad[1:-1, :-2], pad[2:, 1:-1] - pad[:-2, 1:-1])
    norm = np.linalg.norm(n, axis=-1)
    ok = (depth > 0) & (norm > 0)
    for nb in (dpad[1:-1, 2:], dpad[1:-1, :-2], dpad[2:, 1:-1], dpad[:-2, 1:-1]):
        ok &= (nb > 0) & (np.abs(nb - depth) <= 0.05 * depth)
    n = n / np.where(norm > 0, norm, 1.0)[..., None]
    n[~ok] = 0
    got, got_ok = depth_normals(depth, K, 0.05)
    assert np.array_equal(got_ok, ok) and 0 < ok.mean() < 1
    assert np.array_equal(got.view(np.uint32), n.astype(np.float32).view(np.uint32))


def test_radix_edge_sort_is_a_stable_sort():
    from search3d_rec.radix import sort_edges_by_weight

    rng = np.random.default_rng(1)
    w = rng.choice(np.float32([0, 0.5, 1.5, 3.0, np.inf]), 5000).astype(np.float32)
    w[::3] = rng.random(w[::3].shape).astype(np.float32) * 100
    ea, eb = np.arange(5000, dtype=np.int32), rng.integers(0, 5000, 5000).astype(np.int32)
    sa, sb, sw = sort_edges_by_weight(w, ea, eb)
    order = np.argsort(w, kind="stable")
    assert np.array_equal(sa, ea[order]) and np.array_equal(sb, eb[order]) and np.array_equal(sw, w[order])


def test_parallel_kernels_run_from_two_threads_at_once():
    """The 2D segmenter's worker thread and the main thread launch parallel numba kernels concurrently; the
    package asks numba for a thread-safe layer (its `workqueue` fallback aborts the process then)."""
    import threading

    import numba

    from search3d_rec.objects.planes import ransac_plane
    from search3d_rec.radix import sort_edges_by_weight

    assert numba.config.THREADING_LAYER in ("threadsafe", "tbb", "omp") or "NUMBA_THREADING_LAYER" in os.environ
    rng = np.random.default_rng(0)
    w = rng.random(200_000).astype(np.float32)
    ea, eb = np.arange(200_000, dtype=np.int32), np.arange(200_000, dtype=np.int32)[::-1].copy()
    points = rng.random((50_000, 3))
    expected = sort_edges_by_weight(w, ea, eb, 4)[2].copy()
    results, errors = [], []

    def sort_many():
        try:
            for _ in range(20):
                results.append(np.array_equal(sort_edges_by_weight(w, ea, eb, 4)[2], expected))
        except Exception as err:  # noqa: BLE001 - reported below
            errors.append(err)

    worker = threading.Thread(target=sort_many)
    worker.start()
    for _ in range(20):
        ransac_plane(points, 0.01, 200, np.random.default_rng(1))
    worker.join()
    assert not errors and len(results) == 20 and all(results)


def test_segmented_frames_keeps_the_order_and_raises_the_segmenters_error():
    from types import SimpleNamespace

    from search3d_rec.segment_features.fusion import segmented_frames

    frames = [(i, SimpleNamespace(index=i, color=np.full((4, 4, 3), i, np.uint8), depth=None, K=None)) for i in range(7)]

    def segmenter(color, depth, K):
        if int(color[0, 0, 0]) == 5 and fail:
            raise ValueError("frame 5 cannot be segmented")
        return np.full((4, 4), int(color[0, 0, 0]) + 1, np.int32)

    fail = False
    out = list(segmented_frames(iter(frames), segmenter, ahead=2))
    assert [f.index for f, _ in out] == list(range(7)) and [int(lab[0, 0]) for _, lab in out] == list(range(1, 8))
    fail = True
    seen = []
    with pytest.raises(ValueError, match="frame 5"):
        for frame, _ in segmented_frames(iter(frames), segmenter, ahead=2):
            seen.append(frame.index)
    assert seen == [0, 1, 2, 3, 4]
