"""Felzenszwalb segmentation (ScanNet Segmentator semantics) on hand-built meshes."""

import json

import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.parts import (
    absorb_small_segments,
    edge_weights,
    face_edges,
    scene_superpoints,
    segment_mesh,
    segment_object,
    write_segs_json,
)
from search3d_rec.scan import Mesh


def grid(nx: int, ny: int, sx: float, sy: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat nx × ny vertex grid in z = 0 with upward-facing triangles."""
    xs, ys = np.meshgrid(np.linspace(0, sx, nx), np.linspace(0, sy, ny), indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(nx * ny)], axis=1).astype(np.float32)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    return v, f


def box(lo, hi, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed box with n × n vertices per side, outward winding, coincident edge vertices welded."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, faces = [], []
    for axis in range(3):
        u, w = [a for a in range(3) if a != axis]
        for side in (0, 1):
            g, f = grid(n, n, 1.0, 1.0)
            p = np.zeros((len(g), 3))
            p[:, u] = lo[u] + g[:, 0] * (hi[u] - lo[u])
            p[:, w] = lo[w] + g[:, 1] * (hi[w] - lo[w])
            p[:, axis] = hi[axis] if side else lo[axis]
            faces.append(f + sum(len(x) for x in verts))
            verts.append(p)
    return weld(np.concatenate(verts), np.concatenate(faces), centre=(lo + hi) / 2)


def weld(v: np.ndarray, f: np.ndarray, centre=None) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices; optionally orient faces away from `centre`."""
    _, first, inv = np.unique(
        np.round(v * 1e5).astype(np.int64), axis=0, return_index=True, return_inverse=True
    )
    v, f = v[first], inv.reshape(-1)[f]
    if centre is not None:
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - centre) < 0
        f[inward] = f[inward][:, ::-1]
    return v.astype(np.float32), f.astype(np.int32)


def bent_plane(angle_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 2 m × 1 m grid folded by `angle_deg` along x = 1; returns (vertices, faces, side-of-crease)."""
    v, f = grid(41, 20, 2.0, 1.0)
    x = v[:, 0].copy()
    t = np.radians(angle_deg)
    m = x > 1
    v[m, 0] = 1 + (x[m] - 1) * np.cos(t)
    v[m, 2] = (x[m] - 1) * np.sin(t)
    return v, f, x


def test_flat_plane_is_one_segment():
    v, f = grid(40, 40, 1.0, 1.0)
    assert np.all(segment_mesh(v, f, k=0.05, min_vertices=100) == 0)
    assert np.all(segment_mesh(v, f, k=0.01, min_vertices=20) == 0)


@pytest.mark.parametrize("angle", [45, 90])
def test_sharp_crease_splits(angle):
    v, f, x = bent_plane(angle)
    labels = segment_mesh(v, f, k=0.05, min_vertices=100)
    assert labels.max() + 1 == 2
    left, right = np.unique(labels[x < 0.99]), np.unique(labels[x > 1.01])
    assert len(left) == 1 and len(right) == 1 and left[0] != right[0]


def test_two_boxes_joined_at_an_edge_split_into_two():
    a = box((0, 0, 0), (1, 1, 1), 8)
    b = box((1, 1, 0), (2, 2, 1), 8)  # shares the edge x = 1, y = 1 with box a
    v, f = weld(np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1] + len(a[0])]))
    assert len(v) < len(a[0]) + len(b[0])  # the shared edge is welded: one connected mesh
    labels = segment_mesh(v, f, k=0.05, min_vertices=100)
    assert labels.max() + 1 == 2
    in_a = (v <= 1.0 + 1e-6).all(axis=1) & ~((v[:, 0] >= 1 - 1e-6) & (v[:, 1] >= 1 - 1e-6))
    in_b = (v >= [1 - 1e-6, 1 - 1e-6, -1]).all(axis=1) & ~((v[:, 0] <= 1 + 1e-6) & (v[:, 1] <= 1 + 1e-6))
    assert len(np.unique(labels[in_a])) == 1 and len(np.unique(labels[in_b])) == 1
    assert labels[in_a][0] != labels[in_b][0]


def test_min_size_rule_holds():
    v, f = box((0, 0, 0), (1, 1, 1), 21)  # faces of 441 vertices: six segments at k = 0.01
    labels = segment_mesh(v, f, k=0.01, min_vertices=20)
    assert labels.max() + 1 == 6
    for min_vertices in (20, 500, 1000):
        labels = segment_mesh(v, f, k=0.01, min_vertices=min_vertices)
        sizes = np.bincount(labels)
        assert sizes.min() >= min(min_vertices, len(v)), (min_vertices, sizes)
    assert segment_mesh(v, f, k=0.01, min_vertices=len(v)).max() == 0


def test_labels_are_deterministic_and_contiguous():
    v, f = box((0, 0, 0), (1, 2, 0.5), 15)
    rng = np.random.default_rng(0)
    v = v + rng.normal(0, 0.003, v.shape).astype(np.float32)
    first = segment_mesh(v, f, k=0.01, min_vertices=20)
    for _ in range(3):
        assert np.array_equal(first, segment_mesh(v, f, k=0.01, min_vertices=20))
    assert set(np.unique(first)) == set(range(first.max() + 1))
    # numbered in order of the smallest vertex of each segment
    firsts = [np.flatnonzero(first == s)[0] for s in range(first.max() + 1)]
    assert firsts == sorted(firsts)


def test_edge_weights_follow_the_segmentator():
    faces = np.array([[0, 1, 2]])
    a, b = face_edges(faces)
    assert a.tolist() == [0, 0, 2] and b.tolist() == [1, 2, 1]
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    n = np.array([[0, 0, 1], [0, 0.6, 0.8], [0, 0, 1]], np.float32)
    w = edge_weights(v, n, np.array([0, 1]), np.array([1, 0]))
    assert w.dtype == np.float32
    # 0→1: n_b·d = 0 → not convex → 1 − 0.8; 1→0: n_0·d = 0 too
    assert np.allclose(w, [0.2, 0.2])
    n2 = np.array([[0, 0, 1], [0.6, 0, 0.8], [0, 0, 1]], np.float32)
    w2 = edge_weights(v, n2, np.array([0, 1]), np.array([1, 0]))
    assert np.allclose(w2, [0.2**2, 0.2])  # 0→1 convex (n_1·d = 0.6 > 0): squared
    degenerate = edge_weights(v, np.full((3, 3), np.nan, np.float32), np.array([0]), np.array([1]))
    assert np.isinf(degenerate[0])


def test_degenerate_faces_do_not_break_segmentation():
    v, f = grid(30, 30, 1.0, 1.0)
    f = np.concatenate([f, [[0, 0, 1]]]).astype(np.int32)  # zero-area face → NaN normals at 0 and 1
    labels = segment_mesh(v, f, k=0.05, min_vertices=100)
    assert labels.max() == 0


def test_segment_object_uses_only_inner_faces_and_cleans_up():
    v, f, x = bent_plane(90)
    extra_v, extra_f = grid(4, 4, 0.05, 0.05)  # a 16-vertex flake floating nearby
    extra_v = extra_v + np.float32([0.2, 0.2, 0.3])
    mesh = Mesh(np.concatenate([v, extra_v]), np.concatenate([f, extra_f + len(v)]))
    everything = np.arange(mesh.num_vertices)
    labels = segment_object(mesh, everything, k=0.05, min_vertices=100, cleanup_min=30)
    assert labels.shape == (mesh.num_vertices,)
    assert labels.max() + 1 == 2  # the flake (< 30 vertices) joined its nearest kept segment
    assert len(np.unique(labels[len(v) :])) == 1
    left = np.flatnonzero(x < 0.99)
    assert np.all(segment_object(mesh, left) == 0)


def test_object_without_a_big_segment_is_kept_whole():
    v, f = grid(4, 4, 0.1, 0.1)  # 16 vertices: no segment reaches 30
    mesh = Mesh(v, f)
    labels = segment_object(mesh, np.arange(16))
    assert labels.shape == (16,) and np.all(labels == 0)
    assert np.all(absorb_small_segments(v, np.arange(16), 30) == 0)


def test_segment_mesh_rejects_bad_faces():
    v, f = grid(3, 3, 1, 1)
    with pytest.raises(InputError, match="outside"):
        segment_mesh(v, f + 100)


def test_scene_superpoints_and_segs_json(tmp_path):
    v, f = box((0, 0, 0), (1, 1, 1), 11)
    labels = scene_superpoints(Mesh(v, f))
    assert labels.shape == (len(v),) and labels.max() + 1 == 6
    path = write_segs_json(tmp_path / "scene0000_00.segs.json", labels, "scene0000_00")
    doc = json.loads(path.read_text())
    assert doc["params"] == {"kThresh": 0.01, "segMinVerts": 20}
    assert doc["sceneId"] == "scene0000_00"
    assert doc["segIndices"] == labels.tolist()
    assert not list(tmp_path.glob("*.tmp"))


def test_compiled_weights_and_sort_match_the_reference():
    from search3d_rec.parts import _edge_weights_kernel, _vertex_normals, sort_edges

    v, f, _ = bent_plane(60)
    rng = np.random.default_rng(1)
    v = v + rng.normal(0, 0.004, v.shape).astype(np.float32)
    f = np.concatenate([f, [[0, 0, 1]]]).astype(np.int64)  # one degenerate face
    n = _vertex_normals(v, f)
    a, b = face_edges(f)
    ref = edge_weights(v, n, a, b)
    fast = _edge_weights_kernel(v, n, f)
    assert np.isinf(ref).sum() > 0 and np.array_equal(np.isinf(ref), np.isinf(fast))
    assert np.allclose(ref[np.isfinite(ref)], fast[np.isfinite(fast)], atol=1e-6)
    w = np.array([0.5, 0.0, -1e-7, 0.0, np.inf, 0.25], np.float32)
    assert sort_edges(w).tolist() == np.argsort(w, kind="stable").tolist()


# --------------------------------------------------------------------------- parity with the Segmentator
# Plain float32 scalar implementations of the tool's documented rules (no vectorisation, no reordering):
# the compiled kernels must agree with them bit for bit.

F32 = np.float32


def tool_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Unit face normals blended per vertex with lerp: t = 1/(count+1), n = t·n_f + (1 − t)·n."""
    normals = np.zeros((len(v), 3), np.float32)
    counts = np.zeros(len(v), np.int64)
    for i1, i2, i3 in f.tolist():
        a = [F32(v[i2, c]) - F32(v[i1, c]) for c in range(3)]
        b = [F32(v[i3, c]) - F32(v[i1, c]) for c in range(3)]
        n = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        length = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        n = [x / length for x in n]
        for vi in (i1, i2, i3):
            t = F32(1.0) / F32(counts[vi] + 1)
            u = F32(1.0) - t
            for c in range(3):
                normals[vi, c] = t * n[c] + u * normals[vi, c]
            counts[vi] += 1
    return normals


def tool_edges(v: np.ndarray, n: np.ndarray, f: np.ndarray, normalise_first: bool = True):
    """(weights, convex flags, unsquared weights 1 − n_a·n_b) of the 3·F directed edges; the direction is
    made unit *before* the dot product (the tool's rule) unless `normalise_first` is False."""
    w, convex, plain = [], [], []
    for i1, i2, i3 in f.tolist():
        for a, b in ((i1, i2), (i1, i3), (i3, i2)):
            d = [F32(v[b, c]) - F32(v[a, c]) for c in range(3)]
            length = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            dot = n[a, 0] * n[b, 0] + n[a, 1] * n[b, 1] + n[a, 2] * n[b, 2]
            weight = F32(1.0) - dot
            if normalise_first:
                d = [x / length for x in d]
                is_convex = n[b, 0] * d[0] + n[b, 1] * d[1] + n[b, 2] * d[2] > 0
            else:
                is_convex = (n[b, 0] * d[0] + n[b, 1] * d[1] + n[b, 2] * d[2]) / length > 0
            w.append(weight * weight if is_convex else weight)
            convex.append(bool(is_convex))
            plain.append(weight)
    return np.array(w, np.float32), np.array(convex), np.array(plain, np.float32)


def parity_meshes() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Meshes where rounding matters: a tilted flat sheet (n·d ≈ 0 on every edge), a noisy fold, a box."""
    rng = np.random.default_rng(7)
    sheet, sf = grid(30, 30, 1.3, 0.9)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    sheet = (sheet.astype(np.float64) @ q.T + [0.3, -1.2, 2.1]).astype(np.float32)
    fold, ff, _ = bent_plane(35)
    fold = fold + rng.normal(0, 0.003, fold.shape).astype(np.float32)
    bv, bf = box((0.1, 0.2, 0.3), (0.9, 0.7, 1.1), 9)
    return [("tilted sheet", sheet, sf), ("noisy fold", fold, ff), ("box", bv, bf)]


@pytest.mark.parametrize("name,v,f", parity_meshes(), ids=lambda x: x if isinstance(x, str) else "")
def test_vertex_normals_are_bit_identical_to_the_tools(name, v, f):
    from search3d_rec.parts import _vertex_normals

    ref = tool_normals(v, f)
    ours = _vertex_normals(v, f.astype(np.int64))
    assert np.array_equal(ours.view(np.uint32), ref.view(np.uint32)), name
    # the running-mean form n += (n_f − n)/count is the same mean but must round differently here,
    # or this test could not tell the two rules apart
    mean = np.zeros_like(ref)
    counts = np.zeros(len(v))
    for face in f:
        a, b, c = v[face[0]], v[face[1]], v[face[2]]
        nf = np.cross(b - a, c - a).astype(np.float32)
        nf = nf / np.float32(np.sqrt(np.float32((nf * nf).sum())))
        for vi in face:
            counts[vi] += 1
            mean[vi] += (nf - mean[vi]) / np.float32(counts[vi])
    if name != "box":  # the box's faces are axis-aligned: both rules are exact there
        assert not np.array_equal(mean.view(np.uint32), ref.view(np.uint32))


@pytest.mark.parametrize("name,v,f", parity_meshes(), ids=lambda x: x if isinstance(x, str) else "")
def test_convexity_decisions_and_weights_are_the_tools(name, v, f):
    from search3d_rec.parts import _edge_weights_kernel, _vertex_normals

    n = _vertex_normals(v, f.astype(np.int64))
    ref_w, ref_convex, plain = tool_edges(v, n, f)
    ours = _edge_weights_kernel(v, n, f.astype(np.int64))
    assert np.array_equal(ours.view(np.uint32), ref_w.view(np.uint32)), name
    # the same decisions: wherever squaring changes the weight, ours is squared exactly when the tool's
    # edge is convex
    telling = plain * plain != plain
    assert telling.sum() > len(plain) // 3
    assert np.array_equal((ours == plain * plain)[telling], ref_convex[telling])
    if name == "tilted sheet":  # n·d ≈ 0 everywhere: dividing after the dot flips some decisions
        late = tool_edges(v, n, f, normalise_first=False)[1]
        assert (late != ref_convex)[telling].sum() > 0


def plain_segmentation(v: np.ndarray, f: np.ndarray, k: float, min_vertices: int) -> np.ndarray:
    """The whole algorithm in plain Python (stable sort, union by rank, find compressing the query)."""
    n = tool_normals(v, f)
    w = tool_edges(v, n, f)[0]
    a, b = face_edges(f)
    order = np.argsort(w, kind="stable")
    return plain_union_find(len(v), a[order], b[order], w[order], k, min_vertices)


def plain_union_find(
    num: int, a: np.ndarray, b: np.ndarray, w: np.ndarray, k: float, min_vertices: int
) -> np.ndarray:
    """Both passes over edges sorted by weight, every edge visited in each pass, as the tool does."""
    parent, rank, size = list(range(num)), [0] * num, [1] * num
    tau = [np.float32(k)] * num

    def find(x):
        y = x
        while parent[y] != y:
            y = parent[y]
        parent[x] = y
        return y

    def join(x, y):
        if rank[x] > rank[y]:
            parent[y] = x
            size[x] += size[y]
        else:
            parent[x] = y
            size[y] += size[x]
            rank[y] += rank[x] == rank[y]

    a, b, w = a.tolist(), b.tolist(), w.tolist()
    for e in range(len(w)):
        ra, rb = find(a[e]), find(b[e])
        if ra != rb and w[e] <= tau[ra] and w[e] <= tau[rb]:
            join(ra, rb)
            r = find(ra)
            tau[r] = np.float32(w[e]) + np.float32(k) / np.float32(size[r])
    for e in range(len(w)):
        ra, rb = find(a[e]), find(b[e])
        if ra != rb and (size[ra] < min_vertices or size[rb] < min_vertices):
            join(ra, rb)
    return np.array([find(x) for x in range(num)])


@pytest.mark.parametrize("name,v,f", parity_meshes(), ids=lambda x: x if isinstance(x, str) else "")
def test_segmentation_equals_the_plain_reference(name, v, f):
    from search3d_rec.parts import relabel_by_first_vertex

    for k, min_vertices in ((0.01, 20), (0.05, 100)):
        expected = relabel_by_first_vertex(plain_segmentation(v, f, k, min_vertices))
        got = segment_mesh(v, f, k, min_vertices)
        assert np.array_equal(got, expected), (name, k)
        if name != "tilted sheet" and k == 0.01:  # not trivially one segment
            assert expected.max() > 0


def noisy_meshes() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Rough surfaces (many weights above k, so the main pass ends early and many edges stay unjoined),
    with a degenerate face, a duplicate vertex position and an unused vertex."""
    rng = np.random.default_rng(11)
    out = []
    for name, noise in (("rough fold", 0.01), ("very rough fold", 0.03)):
        v, f, _ = bent_plane(50)
        v = v + rng.normal(0, noise, v.shape).astype(np.float32)
        v = np.concatenate([v, v[:1], [[5.0, 5.0, 5.0]]]).astype(np.float32)
        extra = [[0, 0, 1], [len(v) - 2, 1, 2]]  # zero area; an edge of zero length
        out.append((name, v, np.concatenate([f, extra]).astype(np.int32)))
    return out


@pytest.mark.parametrize("name,v,f", noisy_meshes(), ids=lambda x: x if isinstance(x, str) else "")
def test_union_find_shortcuts_leave_the_joins_unchanged(name, v, f):
    from search3d_rec.parts import _felzenszwalb, _sorted_edges, _vertex_normals

    n = _vertex_normals(v, f)
    ea, eb, ws = _sorted_edges(v, n, f)
    assert np.isinf(ws).sum() > 0
    for k, min_vertices in ((0.01, 20), (0.05, 100)):
        assert (ws > 3 * k).mean() > 0.2, name  # the main pass stops long before the last edge
        expected = plain_union_find(len(v), ea, eb, ws, k, min_vertices)
        got = _felzenszwalb(len(v), ea, eb, ws, k, min_vertices)
        assert np.array_equal(got, expected), (name, k)
        assert 2 < len(np.unique(got)) < len(v) // 8


@pytest.mark.parametrize("chunks", [1, 2, 3])
def test_radix_sorted_edges_follow_sort_edges(chunks):
    from search3d_rec.parts import _sorted_edges, _vertex_normals, sort_edges

    name, v, f = noisy_meshes()[0]
    v = v.copy()
    v[:, 2] = np.round(v[:, 2], 1)  # coplanar patches: many weights tie at exactly 0
    n = _vertex_normals(v, f)
    a, b = face_edges(f)
    w = edge_weights(v, n, a, b)
    assert (w == 0).mean() > 0.1 and np.isinf(w).any() and len(np.unique(w)) > 1000
    ea, eb, ws = _sorted_edges(v, n, f.astype(np.int64), chunks)
    order = sort_edges(w)
    assert np.array_equal(ea, a[order]) and np.array_equal(eb, b[order])
    assert np.array_equal(ws.view(np.uint32), w[order].view(np.uint32))


@pytest.mark.parametrize("chunks", [1, 2, 5])
def test_radix_sort_orders_signed_zeros_negatives_and_inf(chunks):
    from search3d_rec.parts import sort_edges
    from search3d_rec.radix import sort_edges_by_weight

    rng = np.random.default_rng(3)
    w = rng.choice(np.float32([0.0, -0.0, -1e-7, -3.0, 1e-8, 0.25, 2.0, np.inf]), size=3000)
    w[::7] = rng.normal(size=w[::7].shape).astype(np.float32)
    w = w.astype(np.float32)
    ea, eb = rng.integers(0, 2**31 - 1, (2, w.size)).astype(np.int32)
    order = sort_edges(w)
    sa, sb, sw = sort_edges_by_weight(w, ea, eb, chunks)
    assert np.array_equal(sa, ea[order]) and np.array_equal(sb, eb[order])
    assert np.array_equal(sw.view(np.uint32), w[order].view(np.uint32))
    # every key the same (no pass moves anything) and high digits the same (those passes are skipped)
    flat = np.full(10, 0.5, np.float32)
    sa, sb, sw = sort_edges_by_weight(flat, ea[:10], eb[:10], chunks)
    assert np.array_equal(sw, flat) and np.array_equal(sa, ea[:10]) and np.array_equal(sb, eb[:10])
    falling = (np.float32(1.0) + np.arange(100, dtype=np.float32) * np.float32(1e-6))[::-1].copy()
    sa, sb, sw = sort_edges_by_weight(falling, ea[:100], eb[:100], chunks)
    assert np.array_equal(sw, falling[::-1]) and np.array_equal(sa, ea[:100][::-1])


def relabel_with_unique(labels: np.ndarray) -> np.ndarray:
    """The readable definition of relabel_by_first_vertex: np.unique, then rank by first occurrence."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(first.shape[0], dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.shape[0])
    return rank[inverse.reshape(-1)]


def test_relabel_by_first_vertex_matches_the_unique_definition():
    from search3d_rec.parts import relabel_by_first_vertex

    rng = np.random.default_rng(5)
    cases = [
        rng.integers(0, 1000, 5000),  # dense ids (union-find roots): the linear pass
        rng.integers(0, 2**40, 300),  # sparse ids
        rng.integers(-50, 50, 400),  # negative ids
        np.zeros(7, np.int64),
        np.array([3], np.int32),
    ]
    for labels in cases:
        got = relabel_by_first_vertex(labels)
        assert got.dtype == np.int32
        assert np.array_equal(got, relabel_with_unique(labels))
    assert relabel_by_first_vertex(np.zeros(0, np.int64)).shape == (0,)
