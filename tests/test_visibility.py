"""Projection, the two visibility tests and the sparse top-K views."""

import numpy as np
import pytest

from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.object_features.views import (
    frame_object_pixels,
    object_views,
    object_visible,
    project,
    rank_views,
    sample_positions,
    segment_visible,
)
from search3d_rec.scan import FrameInfo, Mesh, Scan

W, H = 64, 48
K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]])


def wall_scan(shifts, bad=()):
    """A fronto-parallel wall at z = 2 m (vertex grid), seen by cameras translated along x by `shifts`.

    Objects: 0 = left third, 1 = middle, 2 = right third of the wall; depth rendered analytically.
    """
    xs, ys = np.meshgrid(np.linspace(-2, 2, 161), np.linspace(-1.5, 1.5, 121))
    verts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], 1)
    obj = np.digitize(verts[:, 0], [-2 / 3, 2 / 3]).astype(np.int32)
    infos = []
    for i, s in enumerate(shifts):
        T = np.eye(4)
        T[0, 3] = s
        infos.append(FrameInfo(index=i, timestamp=i, K=K, cam_to_world=T, width=W, height=H, name=str(i)))

    def read(info):
        if info.index in bad:
            raise FrameReadError(f"frame {info.index}: unreadable")
        color = np.zeros((H, W, 3), np.uint8)
        return color, np.full((H, W), 2.0, np.float32)

    return Scan("wall", "test", infos, read, mesh=Mesh(verts, np.zeros((0, 3), np.int32))), obj


def test_sample_positions():
    assert sample_positions(12).tolist() == [0, 5, 10]
    assert sample_positions(3, step=1).tolist() == [0, 1, 2]
    with pytest.raises(InputError):
        sample_positions(10, step=0)


def test_project_matches_pinhole():
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.5]
    X = np.array([[0.3, 0.1, 1.5], [-0.4, 0.3, -1.5]])
    u, v, z = project(X, K, T)
    c = X + T[:3, 3]
    assert np.allclose(z, c[:, 2])
    assert np.allclose(u, 50 * c[:, 0] / c[:, 2] + 32)
    assert np.allclose(v, 50 * c[:, 1] / c[:, 2] + 24)
    u0, v0, _ = project(np.array([[1.0, 1.0, -0.5]]), K, T)  # z == 0 -> NaN, never visible
    assert np.isnan(u0).all() and np.isnan(v0).all()


def test_object_test_edge_cases():
    depth = np.full((H, W), 2.0, np.float32)
    depth[0, 5] = 0.0  # invalid depth
    u = np.array([-0.5, 5.2, 10.9, 10.0, 10.0, 63.99, 64.0, 10.0])
    v = np.array([1.0, 0.3, 3.0, 3.0, 3.0, 47.5, 1.0, 3.0])
    z = np.array([2.0, 0.1, 2.19, 2.21, -2.0, 1.85, 2.0, 2.0])
    idx, lin = object_visible(u, v, z, depth, 0.2)
    # -0.5 is outside (release would fold it onto column 0); d = 0 rejected although |d - z| <= 0.2;
    # 2.21 fails the 0.2 m test; z < 0 rejected; u = 64 outside
    assert idx.tolist() == [2, 5, 7]
    assert lin.tolist() == [3 * W + 10, 47 * W + 63, 3 * W + 10]  # truncation, not rounding


def test_segment_test_edge_cases():
    depth = np.full((H, W), 2.0, np.float32)
    u = np.array([9.6, 9.4, 53.4, 53.6, 20.0, 20.0, 20.0])
    v = np.array([20.0, 20.0, 20.0, 20.0, 37.6, 20.0, 20.0])
    z = np.array([2.0, 2.0, 2.0, 2.0, 2.0, 2.49, 2.51])
    idx, lin = segment_visible(u, v, z, depth, 0.25, 10)
    # 9.6 rounds to 10 (inside), 9.4 to 9 (border); 53.4 -> 53 ok, 53.6 -> 54 = W - 10 out; v 37.6 -> 38 = H - 10 out
    assert idx.tolist() == [0, 2, 5]
    assert lin.tolist() == [20 * W + 10, 20 * W + 53, 20 * W + 20]


def test_projection_consistency_on_rendered_wall():
    scan, obj = wall_scan([0.0])
    f = scan[0]
    u, v, z = project(scan.mesh.vertices, f.K, f.world_to_cam)
    idx, lin = object_visible(u, v, z, f.depth)
    assert idx.size > 1000
    assert np.allclose(f.depth.reshape(-1)[lin], z[idx], atol=1e-5)


def test_counts_and_boxes_are_distinct_pixels():
    scan, obj = wall_scan([0.0])
    f = scan[0]
    counts, boxes = frame_object_pixels(f, scan.mesh.vertices, obj.astype(np.int64), 3)
    u, v, z = project(scan.mesh.vertices, f.K, f.world_to_cam)
    idx, lin = object_visible(u, v, z, f.depth)
    for o in range(3):
        pix = np.unique(lin[obj[idx] == o])
        assert counts[o] == pix.size
        cols, rows = pix % W, pix // W
        assert boxes[o].tolist() == [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1]
    assert counts.sum() < idx.size / 2  # ~6 vertices per pixel here: each pixel counts once per object


def test_rank_views_stable_ties_and_zero_skip():
    counts = np.array([[5, 0], [7, 0], [5, 3], [7, 0], [1, 0]])
    positions = np.array([0, 5, 10, 15, 20])
    r = rank_views(counts, positions, top_k=3)
    assert r[0].tolist() == [1, 3, 0]  # 7 (pos 5) before 7 (pos 15); then the first 5
    assert r[1].tolist() == [2]  # zero-count views skipped
    r = rank_views(counts[::-1], positions[::-1], top_k=2)  # tie rule follows position, not row order
    assert positions[::-1][r[0]].tolist() == [5, 15]


def test_object_views_top_k_and_skipped_frames():
    # camera moves right: the right object gets more visible, the left one less
    scan, obj = wall_scan([-0.6, -0.3, 0.0, 0.3, 0.6, 0.6], bad=(1,))
    views = object_views(scan, obj, 3, np.arange(6), top_k=2)
    assert views.positions.tolist() == [0, 2, 3, 4, 5]
    assert len(scan.skipped_frames) == 1
    assert views.pixel_counts.shape == (5, 3)
    assert views.top_views[2].tolist() == [4, 5]  # tie between identical frames 4 and 5: lower first
    assert views.top_views[0][0] == 0
    for o in range(3):
        assert len(views.top_views[o]) == len(views.top_boxes[o]) == len(views.top_counts[o]) <= 2
        assert (np.diff(views.top_counts[o]) <= 0).all()
        b = views.top_boxes[o]
        assert ((b[:, 0] < b[:, 2]) & (b[:, 1] < b[:, 3]) & (b[:, 2] <= W) & (b[:, 3] <= H)).all()


def test_object_views_unseen_object_and_bad_input():
    scan, obj = wall_scan([0.0])
    views = object_views(scan, obj, 4, [0])  # object 3 has no vertex
    assert views.top_views[3].size == 0 and views.top_boxes[3].shape == (0, 4)
    with pytest.raises(InputError):
        object_views(scan, obj[:-1], 3, [0])
    with pytest.raises(InputError):
        object_views(scan, obj, 2, [0])  # id 2 out of range
    with pytest.raises(InputError):
        object_views(scan, obj, 3, [7])


def dense_top_k(scan, object_ids, num_objects, positions, top_k):
    """The release's dense formulation (views × masks × H × W bool), for a parity check."""
    Wd, Hd = scan.resolution
    masks = np.zeros((len(positions), num_objects, Hd, Wd), bool)
    for f, p in enumerate(positions):
        fr = scan[int(p)]
        u, v, z = project(scan.mesh.vertices, fr.K, fr.world_to_cam)
        idx, lin = object_visible(u, v, z, fr.depth)
        ok = object_ids[idx] >= 0
        masks[f, object_ids[idx][ok], lin[ok] // Wd, lin[ok] % Wd] = True
    counts = masks.sum(axis=(2, 3))
    ranked = []
    for o in range(num_objects):
        order = np.argsort(-counts[:, o], kind="stable")[:top_k]  # positions are increasing here
        ranked.append(order[counts[order, o] > 0])
    return ranked, counts


def test_dense_and_sparse_agree():
    rng = np.random.default_rng(0)
    shifts = rng.uniform(-0.8, 0.8, 9)
    scan, obj = wall_scan(shifts)
    obj = obj.copy()
    obj[rng.random(obj.size) < 0.2] = -1
    pos = np.arange(9)
    views = object_views(scan, obj, 3, pos, top_k=4)
    ranked, counts = dense_top_k(scan, obj, 3, pos, 4)
    assert np.array_equal(views.pixel_counts, counts)
    for o in range(3):
        assert views.top_views[o].tolist() == pos[ranked[o]].tolist()


@pytest.fixture(scope="module")
def room():
    synthetic = pytest.importorskip("loaders.synthetic")
    return synthetic.make_scene("small", seed=1, frames=12)


def test_projection_consistency_synthetic(room):
    scan = room.scan()
    for i in (2, 9):
        f, lab = scan[i], room.render_labels(i)
        u, v, z = project(scan.mesh.vertices, f.K, f.world_to_cam)
        ur, vr = np.rint(u), np.rint(v)
        ok = np.flatnonzero((z > 0) & (ur >= 0) & (ur < f.width) & (vr >= 0) & (vr < f.height))
        px, py = ur[ok].astype(int), vr[ok].astype(int)
        rendered = lab["vertex"][py, px] == ok  # the vertex is what this pixel shows
        assert rendered.sum() > 1000
        assert np.abs(f.depth[py, px] - z[ok])[rendered].max() < 0.02


def test_object_views_synthetic_boxes_cover_objects(room):
    scan = room.scan()
    ids = scan.gt.object_instance
    M = int(ids.max()) + 1
    pos = sample_positions(len(scan), 2)
    views = object_views(scan, ids, M, pos)
    assert views.positions.tolist() == pos.tolist() and views.pixel_counts.shape == (len(pos), M)
    for o in range(M):
        assert 0 < len(views.top_views[o]) <= 5
        assert (np.diff(views.top_counts[o]) <= 0).all()
        p, (x1, y1, x2, y2) = int(views.top_views[o][0]), views.top_boxes[o][0]
        rendered = room.render_labels(p)["object_instance"] == o
        inside = rendered[y1:y2, x1:x2].sum() / rendered.sum()
        assert inside > 0.9  # the box of the visible vertices covers the object's rendered pixels
    ranked, counts = dense_top_k(scan, ids, M, pos, 5)
    assert np.array_equal(counts, views.pixel_counts)
    assert all(np.array_equal(pos[r], t) for r, t in zip(ranked, views.top_views, strict=True))
