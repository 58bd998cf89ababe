"""Object proposals: the geometric backend on a hand-built room, mask files, ground truth."""

import numpy as np
import pytest
import torch

from search3d_rec.errors import InputError
from search3d_rec.objects import propose_objects
from search3d_rec.objects.masks import resolve_overlaps
from search3d_rec.objects.proposals import ObjectProposals
from search3d_rec.scan import GroundTruth, Mesh


def grid_patch(origin, u, v, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat rectangle origin + s·u + t·v (s, t ∈ [0, 1]) with about `spacing` between vertices."""
    origin, u, v = (np.asarray(x, float) for x in (origin, u, v))
    nu = max(2, int(np.ceil(np.linalg.norm(u) / spacing)) + 1)
    nv = max(2, int(np.ceil(np.linalg.norm(v) / spacing)) + 1)
    s, t = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    pts = origin + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return pts, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def dense_box(lo, hi, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed box as six welded grid patches."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    pieces = []
    for axis in range(3):
        u, w = [np.eye(3)[a] * size[a] for a in range(3) if a != axis]
        for side in (lo, hi):
            origin = lo.copy()
            origin[axis] = side[axis]
            pieces.append(grid_patch(origin, u, w, spacing))
    return weld(pieces, centre=(lo + hi) / 2)


def weld(pieces, centre=None, outward: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices; wind faces away from (or towards) `centre`."""
    v = np.concatenate([p[0] for p in pieces])
    offsets = np.cumsum([0] + [len(p[0]) for p in pieces[:-1]])
    f = np.concatenate([p[1] + o for p, o in zip(pieces, offsets, strict=True)])
    _, first, inv = np.unique(
        np.round(v * 1e5).astype(np.int64), axis=0, return_index=True, return_inverse=True
    )
    v, f = v[first], inv.reshape(-1)[f]
    if centre is None:
        centre = v.mean(axis=0)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    away = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - centre) > 0
    f[away != outward] = f[away != outward][:, ::-1]
    return v, f


def hand_built_room() -> tuple[Mesh, np.ndarray]:
    """A 5 × 4 × 2.5 m room (floor, walls, ceiling) with a large table (2 × 1.2 m top on four legs), a
    cabinet against a wall and a box on the floor. Returns the mesh and the true object id per vertex."""
    rooms = [
        grid_patch((0, 0, 0), (5, 0, 0), (0, 4, 0), 0.05),
        grid_patch((0, 0, 2.5), (5, 0, 0), (0, 4, 0), 0.05),
        grid_patch((0, 0, 0), (5, 0, 0), (0, 0, 2.5), 0.05),
        grid_patch((0, 4, 0), (5, 0, 0), (0, 0, 2.5), 0.05),
        grid_patch((0, 0, 0), (0, 4, 0), (0, 0, 2.5), 0.05),
        grid_patch((5, 0, 0), (0, 4, 0), (0, 0, 2.5), 0.05),
    ]
    table = [dense_box((1.5, 1.0, 0.70), (3.5, 2.2, 0.74), 0.02)]
    for x, y in [(1.55, 1.05), (3.40, 1.05), (1.55, 2.10), (3.40, 2.10)]:
        table.append(dense_box((x, y, 0.005), (x + 0.05, y + 0.05, 0.70), 0.02))
    cabinet = [dense_box((0.01, 2.8, 0.005), (0.51, 3.7, 1.2), 0.02)]
    crate = [dense_box((4.0, 0.5, 0.005), (4.4, 0.9, 0.4), 0.02)]
    meshes, ids = [], []
    for obj_id, pieces in [(-1, rooms), (0, table), (1, cabinet), (2, crate)]:
        room = [weld([p], centre=(2.5, 2.0, 1.25), outward=False) for p in pieces]
        for piece in [weld(pieces)] if obj_id >= 0 else room:
            meshes.append(piece)
            ids.append(np.full(len(piece[0]), obj_id))
    v = np.concatenate([m[0] for m in meshes])
    offsets = np.cumsum([0] + [len(m[0]) for m in meshes[:-1]])
    f = np.concatenate([m[1] + o for m, o in zip(meshes, offsets, strict=True)])
    return Mesh(v, f), np.concatenate(ids).astype(np.int32)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = np.intersect1d(a, b, assume_unique=True).size
    return inter / (a.size + b.size - inter)


def check_proposals(p: ObjectProposals, n: int) -> None:
    """Sorted, in range, non-overlapping."""
    seen = np.zeros(n, bool)
    for m in p.masks:
        assert m.dtype.kind == "i" and np.all(np.diff(m) > 0) and m[0] >= 0 and m[-1] < n
        assert not seen[m].any()
        seen[m] = True


def test_geometric_backend_finds_the_furniture_and_keeps_the_table_top():
    mesh, truth = hand_built_room()
    props = propose_objects(mesh)
    check_proposals(props, mesh.num_vertices)
    assert props.backend == "geometric" and props.scores is None
    assert len(props) == 3
    for obj in range(3):
        true = np.flatnonzero(truth == obj)
        assert max(iou(true, m) for m in props.masks) > 0.9, obj
    # the table top (2 × 1.2 m, horizontal) is not mistaken for structure
    table = max(props.masks, key=lambda m: iou(np.flatnonzero(truth == 0), m))
    assert (mesh.vertices[table, 2] > 0.73).sum() > 5000
    # almost nothing of the room shell is proposed
    structure = np.flatnonzero(truth < 0)
    assert np.isin(structure, np.concatenate(props.masks)).mean() < 0.01


def test_geometric_backend_is_deterministic():
    mesh, _ = hand_built_room()
    a = propose_objects(mesh, seed=3)
    b = propose_objects(mesh, seed=3)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a.masks, b.masks, strict=True))


def test_geometric_backend_without_up_axis():
    mesh, truth = hand_built_room()
    props = propose_objects(mesh, up=None)
    assert len(props) == 3


def test_gt_backend():
    mesh, truth = hand_built_room()
    n = mesh.num_vertices
    z = np.zeros(n, np.int32)
    gt = GroundTruth(truth, truth, z, z, z, z)
    props = propose_objects(mesh, "gt", gt=gt)
    check_proposals(props, n)
    assert len(props) == 3 and props.backend == "gt"
    assert np.array_equal(props.labels(n), truth)
    with pytest.raises(InputError, match="ground truth"):
        propose_objects(mesh, "gt")


@pytest.fixture
def masks_and_scores():
    rng = np.random.default_rng(0)
    m = np.zeros((1000, 4), bool)
    m[0:400, 0] = True
    m[300:500, 1] = True  # overlaps mask 0 on 300..399
    m[600:900, 2] = True
    m[850:950, 3] = True  # overlaps mask 2 on 850..899
    return m, rng.random(4).astype(np.float32)


@pytest.mark.parametrize("fmt", ["npy", "npz", "npz-scores", "pt", "pt-dict", "pt-transposed"])
def test_mask_files(tmp_path, masks_and_scores, fmt):
    masks, scores = masks_and_scores
    path = tmp_path / f"masks.{fmt.split('-')[0]}"
    if fmt == "npy":
        np.save(path, masks)
    elif fmt == "npz":
        np.savez(path, masks=masks)
    elif fmt == "npz-scores":
        np.savez(path, masks=masks, scores=scores)
    elif fmt == "pt":
        torch.save(torch.from_numpy(masks), path)
    elif fmt == "pt-dict":
        torch.save({"masks": torch.from_numpy(masks), "scores": torch.from_numpy(scores)}, path)
    else:
        torch.save(torch.from_numpy(masks.T.copy()), path)
    mesh = Mesh(np.zeros((1000, 3)), np.zeros((0, 3)))
    props = propose_objects(mesh, f"masks:{path}")
    check_proposals(props, 1000)
    assert len(props) == 4
    assert sum(len(m) for m in props.masks) == 850
    has_scores = fmt in ("npz-scores", "pt-dict")
    assert (props.scores is not None) == has_scores
    if not has_scores:  # smaller mask wins an overlap
        assert props.masks[1].tolist() == list(range(300, 500))
        assert props.masks[3].tolist() == list(range(850, 950))


def test_overlap_tie_rule_prefers_higher_scores():
    m = np.zeros((10, 2), bool)
    m[:6, 0] = True
    m[4:, 1] = True
    masks, _ = resolve_overlaps(m, np.array([0.9, 0.1]))
    assert masks[0].tolist() == list(range(6)) and masks[1].tolist() == [6, 7, 8, 9]
    masks, _ = resolve_overlaps(m, np.array([0.1, 0.9]))
    assert masks[0].tolist() == [0, 1, 2, 3] and masks[1].tolist() == list(range(4, 10))
    masks, _ = resolve_overlaps(m)  # no scores: the smaller (here equal: the earlier) mask
    assert masks[0].tolist() == list(range(6))
    m[:, 1] = False
    m[5, 1] = True  # fully inside mask 0 and smaller: mask 1 keeps vertex 5, mask 0 the rest
    masks, _ = resolve_overlaps(m)
    assert masks[1].tolist() == [5] and 5 not in masks[0]


def test_mask_file_errors(tmp_path):
    np.save(tmp_path / "m.npy", np.zeros((500, 3), bool))
    mesh = Mesh(np.zeros((400, 3)), np.zeros((0, 3)))
    with pytest.raises(InputError, match="500.*400"):
        propose_objects(mesh, f"masks:{tmp_path / 'm.npy'}")
    with pytest.raises(InputError, match="does not exist"):
        propose_objects(mesh, f"masks:{tmp_path / 'nope.npy'}")
    (tmp_path / "m.txt").write_text("1")
    with pytest.raises(InputError, match="unknown type"):
        propose_objects(mesh, f"masks:{tmp_path / 'm.txt'}")
    with pytest.raises(InputError, match="unknown object backend"):
        propose_objects(mesh, "mask3d")


def test_geometric_backend_on_the_fused_redwood_frames(redwood_dir):
    from test_reconstruct import redwood_scan

    from search3d_rec.geometry import fuse_tsdf

    mesh = fuse_tsdf(redwood_scan(redwood_dir), voxel_size=0.02)
    props = propose_objects(mesh, seed=0)  # this world is y-up: the floor test falls back to contact
    check_proposals(props, mesh.num_vertices)
    assert 3 <= len(props) <= 20
    covered = props.labels(mesh.num_vertices) >= 0
    y = mesh.vertices[:, 1]
    floor = y < np.percentile(y, 1) + 0.03
    assert covered[floor].mean() < 0.2  # the floor is structure
    assert 0.2 < covered.mean() < 0.8  # furniture and curtains are objects, the floor and back wall not
    for m in props.masks:
        assert np.ptp(mesh.vertices[m], axis=0).max() < 2.0  # no proposal spans the room


def test_ransac_plane_is_deterministic_and_finds_the_plane():
    from search3d_rec.objects.planes import find_structure_planes, ransac_plane

    rng = np.random.default_rng(3)
    floor = np.c_[rng.uniform(0, 4, (3000, 2)), rng.normal(0.5, 0.005, 3000)]  # z = 0.5 ± 5 mm
    clutter = rng.uniform(0, 4, (1000, 3))
    points = np.vstack([clutter, floor])
    inliers = ransac_plane(points, 0.03, 1000, np.random.default_rng(0))
    assert np.count_nonzero(inliers >= 1000) >= 0.99 * 3000 and np.count_nonzero(inliers < 1000) < 30
    runs = [find_structure_planes(points, seed=5) for _ in range(3)]
    for other in runs[1:]:  # Open3D's threaded RANSAC gave planes millimetres apart from call to call
        assert [(p.offset, p.reason, *p.normal) for p in other] == [(p.offset, p.reason, *p.normal) for p in runs[0]]
    assert abs(abs(runs[0][0].normal[2]) - 1) < 1e-3 and abs(abs(runs[0][0].offset) - 0.5) < 0.005
