"""Procedural rooms: ground-truth consistency, rendering against the mesh, determinism, URI parsing."""

from __future__ import annotations

import numpy as np
import pytest

from loaders import open_scan
from loaders.registry import find_loader
from loaders.synthetic import (
    COLORS,
    MATERIAL_ADJECTIVES,
    MATERIALS,
    OBJECT_PARTS,
    ROOM_KINDS,
    TRAIN_SEED_START,
    make_scene,
    parse_uri,
)
from search3d_rec.errors import InputError


@pytest.fixture(scope="module")
def small():
    return make_scene("small", seed=0)


def _mesh_distance(scene, points: np.ndarray) -> np.ndarray:
    return scene.renderer.distance(points)


def test_vocabulary_is_public_and_consistent():
    assert len(OBJECT_PARTS) >= 8 and len(MATERIALS) >= 6
    assert set(MATERIAL_ADJECTIVES) == set(MATERIALS)
    assert all(len(rgb) == 3 for rgb in COLORS.values())
    assert "small" in ROOM_KINDS and TRAIN_SEED_START == 1000
    from loaders.synthetic.layout import ROOM_SPECS

    assert tuple(ROOM_SPECS) == ROOM_KINDS  # catalog.ROOM_KINDS and layout.ROOM_SPECS list the same kinds


def test_ground_truth_is_complete_and_nested(small):
    gt, n = small.gt, small.mesh.num_vertices
    for name in ("object_instance", "part_instance", "object_class", "part_class", "material", "color_name"):
        assert getattr(gt, name).shape == (n,)
    assert (gt.object_class >= 0).all() and (gt.material >= 0).all() and (gt.color_name >= 0).all()
    structure = gt.object_instance < 0
    assert structure.any() and (~structure).any()
    assert (gt.part_instance[structure] == -1).all() and (gt.part_class[structure] == -1).all()
    assert {gt.object_labels[c] for c in np.unique(gt.object_class[structure])} <= {
        "floor",
        "wall",
        "ceiling",
    }
    assert (gt.part_instance[~structure] >= 0).all() and (gt.part_class[~structure] >= 0).all()
    # each part lies in exactly one object, and its part class belongs to that object's class
    for part in np.unique(gt.part_instance[~structure]):
        sel = gt.part_instance == part
        assert len(np.unique(gt.object_instance[sel])) == 1
        assert len(np.unique(gt.material[sel])) == 1 and len(np.unique(gt.color_name[sel])) == 1
        obj_cls, part_cls = gt.part_name_of(int(part))
        assert part_cls in OBJECT_PARTS[obj_cls]
    assert small.mesh.colors is not None and small.mesh.colors.shape == (n, 3)


def test_each_part_is_one_connected_piece(small):
    import open3d as o3d

    gt, mesh = small.gt, small.mesh
    for part in np.unique(gt.part_instance[gt.part_instance >= 0])[:40]:
        keep = np.flatnonzero(gt.part_instance == part)
        faces = mesh.faces[np.isin(mesh.faces[:, 0], keep)]
        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(mesh.vertices.astype(np.float64)), o3d.utility.Vector3iVector(faces)
        )
        clusters = np.asarray(m.cluster_connected_triangles()[0])
        assert len(np.unique(clusters)) == 1


def test_rendered_depth_lies_on_the_mesh(small):
    i = 5
    _, depth = small.render(i)
    K, pose = small.K, small.poses[i]
    v, u = np.nonzero(depth > 0)
    pick = np.random.default_rng(0).choice(len(u), 3000, replace=False)
    u, v, z = u[pick], v[pick], depth[v[pick], u[pick]]
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    assert np.percentile(_mesh_distance(small, world), 99) < 1e-3


def test_render_shapes_and_labels_agree_with_depth(small):
    color, depth = small.render(0)
    assert color.shape == (small.height, small.width, 3) and color.dtype == np.uint8
    assert depth.shape == (small.height, small.width) and depth.dtype == np.float32
    labels = small.render_labels(0)
    valid = depth > 0
    assert ((labels["face"] >= 0) == valid).all()
    assert (labels["object_instance"][~valid] == -1).all()
    on_object = labels["object_instance"] >= 0
    assert on_object.any() and (labels["part_instance"][on_object] >= 0).all()
    assert (labels["part_instance"][~on_object] == -1).all()
    # pixel labels are those of the vertex they name
    vertex = labels["vertex"][valid]
    assert (small.gt.object_instance[vertex] == labels["object_instance"][valid]).all()
    assert color[valid].mean() > 20  # lit, not black


def test_same_seed_is_identical_and_other_seed_differs():
    a, b = make_scene("small", seed=3), make_scene("small", seed=3)
    c = make_scene("small", seed=4)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.colors, b.mesh.colors)
    assert np.array_equal(a.gt.part_instance, b.gt.part_instance)
    assert np.array_equal(np.stack(a.poses), np.stack(b.poses))
    ca, da = a.render(2)
    cb, db = b.render(2)
    assert np.array_equal(ca, cb) and np.array_equal(da, db)
    assert a.mesh.num_vertices != c.mesh.num_vertices or not np.array_equal(a.mesh.vertices, c.mesh.vertices)


def test_objects_are_separated_from_each_other():
    scene = make_scene("living_room", seed=1, frames=2, width=64, height=48)
    gt, verts = scene.gt, scene.mesh.vertices
    boxes = []
    for obj in np.unique(gt.object_instance[gt.object_instance >= 0]):
        p = verts[gt.object_instance == obj]
        boxes.append((obj, p))
        assert p[:, 2].min() >= -1e-4  # nothing below the floor
    from scipy.spatial import cKDTree

    # no vertex of one object within 1 cm of another object's vertices (monitors stand 1 cm above desks)
    for i, (_, p) in enumerate(boxes):
        tree = cKDTree(p)
        for _, q in boxes[i + 1 :]:
            assert tree.query(q, distance_upper_bound=0.009)[0].min() == np.inf
    # objects keep a gap to the walls; what stands on furniture floats 1 cm above it, the rest is on the floor
    sx, sy, sz = scene.room_size
    furniture = verts[gt.object_instance >= 0]
    assert furniture[:, 0].min() > 0.02 and furniture[:, 1].min() > 0.02
    assert (
        furniture[:, 0].max() < sx - 0.02 and furniture[:, 1].max() < sy - 0.02 and furniture[:, 2].max() < sz
    )
    for o in scene.objects:
        lowest = verts[gt.object_instance == o.instance][:, 2].min()
        assert (lowest > 0.005) if o.standing_on >= 0 else (abs(lowest) < 1e-4), o.cls


def test_classes_and_materials_over_a_few_seeds():
    classes, materials = set(), set()
    for kind, seed in [("living_room", 0), ("bedroom", 1), ("office", 2), ("laundry", 3)]:
        scene = make_scene(kind, seed=seed, frames=1, width=32, height=24)
        gt = scene.gt
        classes |= {o.cls for o in scene.objects}
        materials |= {gt.material_labels[m] for m in np.unique(gt.material)}
    assert len(classes) >= 8, classes
    assert len(materials) >= 6, materials


def test_camera_is_smooth_and_at_human_height():
    scene = make_scene("living_room", seed=0)
    poses = np.stack(scene.poses)
    assert len(poses) == 120
    assert (poses[:, 2, 3] > 1.3).all() and (poses[:, 2, 3] < 1.7).all()
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 0.12
    angles = [
        np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)))
        for a, b in zip(poses[:-1], poses[1:], strict=True)
    ]
    assert max(angles) < 8.0
    K = scene.K
    assert 500 < K[0, 0] < 620 and abs(K[0, 2] - 319.5) < 1 and abs(K[1, 2] - 239.5) < 1


def test_scan_is_lazy_and_carries_metadata():
    scan = open_scan("synthetic:small?seed=2&frames=5")
    assert len(scan) == 5 and scan.loader == "synthetic" and scan.has_poses
    assert scan.mesh is not None and scan.gt is not None
    assert scan.metadata["seed"] == 2 and scan.metadata["kind"] == "small"
    assert [i.timestamp for i in scan.infos[:3]] == [0, 33333333, 66666667]
    frame = scan[4]
    assert frame.color.shape == (240, 320, 3) and frame.depth.shape == (240, 320)


def test_uri_parsing_and_options():
    assert parse_uri("synthetic") == {"kind": "living_room"}
    assert parse_uri(
        "synthetic:bedroom?seed=3&frames=60&width=320&height=240&objects=5&depth_noise=0.01"
    ) == {
        "kind": "bedroom",
        "seed": 3,
        "frames": 60,
        "width": 320,
        "height": 240,
        "num_objects": 5,
        "depth_noise": 0.01,
    }
    assert find_loader("synthetic:small").name == "synthetic"
    scan = open_scan("synthetic:small?frames=3", frames=2, seed=5)
    assert len(scan) == 2 and scan.metadata["seed"] == 5


@pytest.mark.parametrize(
    "uri",
    [
        "synthetic:castle",
        "synthetic:small?colour=red",
        "synthetic:small?seed=x",
        "synthetic:small?seed",
        "synthetic:small?frames=0",
    ],
)
def test_bad_uris_raise_one_line_input_errors(uri):
    with pytest.raises(InputError) as err:
        open_scan(uri)
    assert "\n" not in str(err.value)


def test_unknown_kind_lists_valid_ones():
    with pytest.raises(InputError, match="living_room"):
        make_scene("castle")
    with pytest.raises(InputError, match="valid options"):
        open_scan("synthetic:small", colour="red")


def test_noise_options_change_depth_and_reported_poses():
    clean = make_scene("small", seed=0, frames=3)
    noisy = make_scene("small", seed=0, frames=3, depth_noise=0.01, pose_noise=0.01)
    _, d0 = clean.render(1)
    _, d1 = noisy.render(1)
    valid = d0 > 0
    assert ((d1 > 0) == valid).all() and not np.allclose(d0[valid], d1[valid])
    assert np.array_equal(clean.poses[1], noisy.poses[1])
    assert not np.allclose(noisy.reported_poses[1], noisy.poses[1])
