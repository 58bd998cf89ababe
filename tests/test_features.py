"""Object features (top-K crops) and segment features (2D regions fused onto 3D segments)."""

import numpy as np
import pytest
from stand_ins import colour_histograms

from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.object_features.encode import object_features
from search3d_rec.object_features.views import object_views, project, segment_visible
from search3d_rec.scan import FrameInfo, Mesh, Scan
from search3d_rec.segment_features.fusion import fuse_frame, region_boxes, segment_features
from search3d_rec.segment_features.segments2d import get_segmenter

W, H = 96, 72
K = np.array([[60.0, 0, 48.0], [0, 60.0, 36.0], [0, 0, 1]])
# six vertical stripes on a wall at z = 2 m; stripe s has colour COLOURS[s]
EDGES = np.linspace(-2, 2, 7)
COLOURS = np.array(
    [[200, 40, 40], [40, 180, 40], [40, 40, 200], [200, 200, 40], [40, 200, 200], [200, 40, 200]]
)


class HistogramEncoder:
    """Test-only stand-in for a vision-language encoder: unit 4×4×4 colour histogram of the crop."""

    name = "test-histogram"
    dim = 64

    def __init__(self):
        self.calls = 0

    def encode_images(self, images):
        self.calls += 1
        return colour_histograms(images)


def stripe_scan(shifts):
    """Wall of six coloured stripes, cameras translated along x; colour and depth rendered analytically."""
    xs, ys = np.meshgrid(np.linspace(-2, 2, 161), np.linspace(-1.5, 1.5, 121))
    verts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], 1)
    stripe = np.clip(np.digitize(verts[:, 0], EDGES[1:-1]), 0, 5).astype(np.int32)
    infos = []
    for i, s in enumerate(shifts):
        T = np.eye(4)
        T[0, 3] = s
        infos.append(FrameInfo(index=i, timestamp=i, K=K, cam_to_world=T, width=W, height=H, name=str(i)))
    reads = []

    def read(info):
        reads.append(info.index)
        x = (np.arange(W) - K[0, 2]) / K[0, 0] * 2.0 + info.cam_to_world[0, 3]
        col = np.clip(np.digitize(x, EDGES[1:-1]), 0, 5)
        color = np.broadcast_to(COLOURS[col][None].astype(np.uint8), (H, W, 3)).copy()
        return color, np.full((H, W), 2.0, np.float32)

    scan = Scan("stripes", "test", infos, read, mesh=Mesh(verts, np.zeros((0, 3), np.int32)))
    return scan, stripe, reads


def test_object_features_match_object_colour():
    scan, stripe, reads = stripe_scan([-0.8, -0.4, 0.0, 0.4, 0.8, 1.2])
    obj = stripe // 2  # 3 objects of two stripes each
    views = object_views(scan, obj, 4, np.arange(6), top_k=2)  # object 3 never seen
    reads.clear()
    enc = HistogramEncoder()
    got = {}
    feats = object_features(
        scan, views, enc, on_crops=lambda o, crops, rows: got.setdefault(o, (crops, rows))
    )
    assert feats.shape == (4, 64) and feats.dtype == np.float32
    assert np.allclose(np.linalg.norm(feats[:3], axis=1), 1, atol=1e-5)
    assert not feats[3].any() and 3 not in got
    # only the top views' frames are re-read, each once
    top = sorted({int(p) for t in views.top_views for p in t})
    assert sorted(reads) == top
    assert enc.calls <= 1 + len(top) * 6 // 32 + 1  # crops of several objects share batches
    for o in range(3):
        crops, rows = got[o]
        assert len(crops) == len(views.top_views[o]) * 3 and rows.shape == (len(crops), 6)
        assert rows[:, 1].tolist() == [0, 1, 2] * len(views.top_views[o])
        for c, r in zip(crops, rows, strict=True):
            assert c.shape == (r[5] - r[3], r[4] - r[2], 3)
    # each object's feature is closer to the histograms of its own stripes than to the others'
    ref = enc.encode_images([np.broadcast_to(c.astype(np.uint8), (4, 4, 3)) for c in COLOURS])
    sims = feats[:3] @ ref.T
    for o in range(3):
        assert sims[o, 2 * o : 2 * o + 2].min() > np.delete(sims[o], [2 * o, 2 * o + 1]).max()


def test_object_features_mean_of_unit_crops():
    scan, stripe, _ = stripe_scan([0.0])
    obj = np.where(stripe == 2, 0, -1)
    views = object_views(scan, obj, 1, [0])
    enc = HistogramEncoder()
    crops = []
    feats = object_features(scan, views, enc, levels=2, ratio=0.5, on_crops=lambda o, c, r: crops.extend(c))
    expected = normalize_rows(enc.encode_images(crops).mean(0, keepdims=True))
    assert np.allclose(feats, expected, atol=1e-6)


def stripe_hierarchy(stripe):
    """Objects = pairs of stripes, segments = stripes (global ids 0..5), plus one unseen segment 6."""
    return Hierarchy(
        object_ids=(stripe // 2).astype(np.int32),
        segment_ids=stripe.astype(np.int32),
        segment_object=np.array([0, 0, 1, 1, 2, 2, 2], np.int32),
        num_objects=3,
    )


class StripeSegmenter:
    """Test-only segmenter: one region per colour."""

    name = "test-stripes"

    def __call__(self, color, depth=None, K=None):
        key = color[..., 0].astype(int) * 65536 + color[..., 1].astype(int) * 256 + color[..., 2]
        return (np.unique(key, return_inverse=True)[1].reshape(key.shape) + 1).astype(np.int32)


def test_fuse_frame_matches_brute_force():
    scan, stripe, _ = stripe_scan([0.3])
    f = scan[0]
    labels = StripeSegmenter()(f.color)
    feats = np.random.default_rng(0).normal(size=(labels.max(), 8))
    got = fuse_frame(f, labels, feats, scan.mesh.vertices, stripe.astype(np.int64), 6)
    u, v, z = project(scan.mesh.vertices, f.K, f.world_to_cam)
    idx, lin = segment_visible(u, v, z, f.depth)
    ref = np.zeros((6, 8))
    np.add.at(ref, stripe[idx], feats[labels.reshape(-1)[lin] - 1])
    assert np.allclose(got, ref)


def test_segment_features_colour_parts_and_views():
    scan, stripe, _ = stripe_scan([-0.6, 0.0, 0.6])
    hier = stripe_hierarchy(stripe)
    enc = HistogramEncoder()
    seen = []
    feats = segment_features(
        scan,
        scan.mesh,
        hier,
        [0, 1, 2],
        enc,
        StripeSegmenter(),
        on_label_map=lambda fr, lab: seen.append((fr.index, lab.max())),
    )
    assert feats.shape == (7, 64) and [s[0] for s in seen] == [0, 1, 2]
    assert np.allclose(np.linalg.norm(feats[:6], axis=1), 1, atol=1e-5) and not feats[6].any()
    # the same segment from two frames agrees more than two different-coloured segments do
    # (stripes 2 and 3 are fully inside both frames' border cut)
    f0 = segment_features(scan, scan.mesh, hier, [0], enc, StripeSegmenter())
    f2 = segment_features(scan, scan.mesh, hier, [2], enc, StripeSegmenter())
    same = min(float(f0[s] @ f2[s]) for s in (2, 3))
    diff = max(float(feats[a] @ feats[b]) for a in range(6) for b in range(6) if a != b)
    assert same > diff


def test_segment_features_default_segmenter_separates_stripes():
    scan, stripe, _ = stripe_scan([-0.5, 0.5])
    hier = stripe_hierarchy(stripe)
    feats = segment_features(scan, scan.mesh, hier, [0, 1], HistogramEncoder(), get_segmenter("default"))
    cos = feats[:6] @ feats[:6].T
    assert (np.diag(cos) > 0.99).all()
    assert cos[~np.eye(6, dtype=bool)].max() < 0.9


def test_region_boxes_expand_once():
    lab = np.zeros((40, 50), np.int32)
    lab[10:20, 5:35] = 1  # w = 30, h = 10 -> grow by 3 and 1
    lab[0:2, 48:50] = 2  # at the corner: clipped
    assert region_boxes(lab).tolist() == [[2, 9, 38, 21], [48, 0, 50, 2]]
    lab[lab == 2] = 3
    with pytest.raises(InputError):
        region_boxes(lab)


def test_segment_features_bad_input():
    scan, stripe, _ = stripe_scan([0.0])
    hier = stripe_hierarchy(stripe)
    hier.segment_ids = hier.segment_ids[:-1]
    with pytest.raises(InputError):
        segment_features(scan, scan.mesh, hier, [0], HistogramEncoder(), StripeSegmenter())


# --------------------------------------------------------------------------- on a synthetic room


@pytest.fixture(scope="module")
def room():
    synthetic = pytest.importorskip("loaders.synthetic")
    return synthetic.make_scene("small", seed=3, frames=12)


def demo_encoder():
    from search3d_rec.encoders import get_encoder

    try:
        return get_encoder("demo", device="cpu")
    except InputError as err:
        pytest.skip(f"demo encoder unavailable: {err}")


@pytest.fixture(params=["histogram", "demo"])
def encoder(request):
    return HistogramEncoder() if request.param == "histogram" else demo_encoder()


def gt_hierarchy(gt):
    """Objects = GT object instances, segments = GT parts (renumbered 0..S-1)."""
    inside = (gt.object_instance >= 0) & (gt.part_instance >= 0)
    parts, seg = np.unique(gt.part_instance[inside], return_inverse=True)
    segment_ids = np.full(gt.part_instance.shape, -1, np.int32)
    segment_ids[inside] = seg
    first = np.array([np.flatnonzero(gt.part_instance == p)[0] for p in parts])
    hier = Hierarchy(
        object_ids=gt.object_instance.astype(np.int32),
        segment_ids=segment_ids,
        segment_object=gt.object_instance[first].astype(np.int32),
        num_objects=int(gt.object_instance.max()) + 1,
    )
    return hier, first


def test_segment_features_synthetic_parts(room, encoder):
    scan = room.scan()
    hier, first = gt_hierarchy(scan.gt)
    seg = get_segmenter("default")
    maps = []
    fa = segment_features(
        scan, scan.mesh, hier, np.arange(0, 6), encoder, seg, on_label_map=lambda f, m: maps.append(m)
    )
    fb = segment_features(scan, scan.mesh, hier, np.arange(6, 12), encoder, seg)
    for m in maps:  # non-overlapping label maps, no region under 75 px
        ids, counts = np.unique(m, return_counts=True)
        assert (counts[ids > 0] >= 75).all()
    both = np.flatnonzero(fa.any(1) & fb.any(1))
    assert len(both) >= 4
    colour, material = scan.gt.color_name[first], scan.gt.material[first]
    same = np.mean([fa[s] @ fb[s] for s in both])
    diff = np.mean(
        [fa[a] @ fb[b] for a in both for b in both if colour[a] != colour[b] or material[a] != material[b]]
    )
    # the same part seen in other frames agrees more than parts of other colour/material
    assert same > diff + 0.05


def test_object_features_synthetic(room, encoder):
    scan = room.scan()
    hier, _ = gt_hierarchy(scan.gt)
    M = hier.num_objects
    views = object_views(scan, hier.object_ids, M, np.arange(0, 12, 2))
    counts = {}
    feats = object_features(scan, views, encoder, on_crops=lambda o, c, r: counts.setdefault(o, len(c)))
    assert feats.shape == (M, encoder.dim)
    assert np.allclose(np.linalg.norm(feats, axis=1), 1, atol=1e-5)
    assert all(counts[o] == 3 * len(views.top_views[o]) for o in range(M))
    if encoder.name != "test-histogram":  # a real encoder: each object is nearest to its own class name
        names = [scan.gt.object_class_of(o) for o in range(M)]
        text = encoder.encode_texts([n.replace("_", " ") for n in names])
        sims = feats @ text.T
        assert np.mean(np.diag(sims)) > np.mean(sims[~np.eye(M, dtype=bool)])


class CountingEncoder(HistogramEncoder):
    """HistogramEncoder that records how many crops it was given, per call."""

    batch_size = 64

    def __init__(self):
        super().__init__()
        self.sizes = []

    def encode_images(self, images):
        self.sizes.append(len(images))
        return super().encode_images(images)


def test_segment_features_pool_crops_across_frames_with_the_same_result():
    scan, stripe, _ = stripe_scan([-0.6, -0.3, 0.0, 0.3, 0.6])
    hier = stripe_hierarchy(stripe)
    per_frame, pooled = CountingEncoder(), CountingEncoder()
    one = segment_features(scan, scan.mesh, hier, range(5), per_frame, StripeSegmenter(), batch_size=1)
    many = segment_features(scan, scan.mesh, hier, range(5), pooled, StripeSegmenter())
    assert np.allclose(one, many, atol=1e-6)
    assert max(per_frame.sizes) == 1 and len(pooled.sizes) == 1  # all frames' regions in one batch
    assert pooled.sizes[0] == sum(per_frame.sizes)


def test_identical_crops_are_encoded_once():
    from search3d_rec.object_features.encode import encode_crops

    rng = np.random.default_rng(0)
    crops = [rng.integers(0, 255, (8 + i, 9, 3), dtype=np.uint8) for i in range(4)]
    enc = CountingEncoder()
    keys = ["a", "b", "a", "c"]
    out = encode_crops(enc, [crops[0], crops[1], crops[0], crops[3]], keys=keys)
    assert enc.sizes == [3]
    assert np.array_equal(out[0], out[2]) and np.allclose(
        out, encode_crops(enc, [crops[0], crops[1], crops[0], crops[3]])
    )
