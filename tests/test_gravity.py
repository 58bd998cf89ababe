"""Gravity: the up vector of Z-up and camera-first worlds, and a recording that shows the floor down."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

os.environ.setdefault("RERUN_LOG_TIME", "0")

from loaders import open_scan  # noqa: E402
from search3d_rec.gravity import angle_deg, camera_up, estimate_up, rotation_to_z  # noqa: E402
from search3d_rec.scan import Mesh  # noqa: E402


@pytest.fixture(scope="module")
def room():
    return open_scan("synthetic:small?seed=1")


def _camera_first(scan, tilt_deg: float = 0.0):
    """The room in the first camera's frame (as a Redwood/TUM/KISS-ICP world is), optionally tilted more.

    Returns (mesh, cam_to_world list, the true up in that frame).
    """
    poses = [info.cam_to_world for info in scan.infos]
    W = np.linalg.inv(poses[0])
    if tilt_deg:
        c, s = np.cos(np.radians(tilt_deg)), np.sin(np.radians(tilt_deg))
        W = np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]]) @ W
    vertices = scan.mesh.vertices.astype(np.float64) @ W[:3, :3].T + W[:3, 3]
    mesh = dataclasses.replace(scan.mesh, vertices=vertices.astype(np.float32))
    return mesh, [W @ T for T in poses], W[:3, :3] @ np.array([0.0, 0.0, 1.0])


def test_z_up_input_is_detected_as_such(room):
    g = estimate_up(room.mesh, [i.cam_to_world for i in room.infos])
    assert g.source == "z-up input"
    np.testing.assert_array_equal(g.up, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(g.rotation(), np.eye(3))


@pytest.mark.parametrize("tilt", [0.0, 25.0])
def test_camera_first_world_up_within_3_degrees(room, tilt):
    mesh, poses, truth = _camera_first(room, tilt)
    assert angle_deg(truth, [0, 0, 1]) > 30  # the world really is not Z-up
    g = estimate_up(mesh, poses)
    assert g.source == "floor"
    assert angle_deg(g.up, truth) < 3.0
    assert g.floor is not None and g.floor.structural


@pytest.mark.parametrize("tilt", [None, 10.0])
def test_object_step_reusing_the_gravity_plane_search_finds_the_same_objects(room, tilt):
    from search3d_rec.objects.geometric import geometric_objects
    from search3d_rec.objects.planes import find_structure_planes, judge_tilt

    mesh, poses = (room.mesh, [i.cam_to_world for i in room.infos]) if tilt is None else _camera_first(room, tilt)[:2]
    g = estimate_up(mesh, poses)
    assert g.search is not None and g.search.serves(mesh, 20000, 0, 0.03, 1.0, 0.2)
    fresh = find_structure_planes(g.search.points, up=g.up)
    judged = judge_tilt(g.search.planes, g.up)
    assert [(p.structural, p.reason) for p in judged] == [(p.structural, p.reason) for p in fresh]
    a = geometric_objects(mesh, up=tuple(g.up))
    b = geometric_objects(mesh, up=tuple(g.up), plane_search=g.search)
    assert len(a.masks) == len(b.masks) >= 2
    assert all(np.array_equal(x, y) for x, y in zip(a.masks, b.masks, strict=True))
    other = dataclasses.replace(mesh)  # another mesh object: the search is not used for it
    assert not g.search.serves(other, 20000, 0, 0.03, 1.0, 0.2)


def test_cameras_fallback_without_a_floor(room):
    """A mesh with no large plane (the floor removed): the cameras' mean up, within their pitch."""
    mesh, poses, truth = _camera_first(room)
    height = mesh.vertices.astype(np.float64) @ truth
    keep_faces = (height[mesh.faces] > height.min() + 0.05).all(axis=1)
    no_floor = Mesh(mesh.vertices, mesh.faces[keep_faces], mesh.colors)
    g = estimate_up(no_floor, poses, min_plane_extent=50.0)  # no plane is large enough to count
    assert g.source == "cameras"
    assert angle_deg(g.up, camera_up(poses)) < 1e-6
    assert angle_deg(g.up, truth) < 15.0  # the synthetic cameras look slightly down


def test_no_mesh_no_cameras_defaults_to_z():
    g = estimate_up(None, [])
    assert g.source == "default" and g.as_dict() == {"up": [0.0, 0.0, 1.0], "up_source": "default"}


@pytest.mark.parametrize("up", [[0, 0, 1], [0, 0, -1], [0, -1, 0], [0.3, -0.8, 0.2]])
def test_rotation_to_z(up):
    R = rotation_to_z(np.asarray(up, float))
    np.testing.assert_allclose(R @ (np.asarray(up) / np.linalg.norm(up)), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_recording_of_a_camera_first_room_has_its_floor_along_plus_z(room, tmp_path):
    """The recorder's one transform on /world turns the camera-first room floor-down: the floor's normal,
    computed from the logged mesh with the logged transform applied, is +Z."""
    from rerun.chunk import RrdReader

    from recorders.rerun import RerunRecorder

    mesh, poses, truth = _camera_first(room, 10.0)
    scan = room.with_infos(
        [dataclasses.replace(i, cam_to_world=T) for i, T in zip(room.infos, poses, strict=True)]
    )
    scan = scan.with_mesh(mesh)
    out = tmp_path / "camera_first.rrd"
    rec = RerunRecorder(out)
    rec.on_scan(scan)
    gravity = estimate_up(mesh, poses)
    rec.on_geometry(mesh, "given", gravity=gravity)
    rec.close()
    logged = {}
    for ch in RrdReader(str(out)).store().stream():
        rb = ch.to_record_batch()
        for name in rb.schema.names:
            if ch.entity_path in ("/world", "/world/scene") and ":" in name:
                logged[(ch.entity_path, name)] = rb.column(name).to_pylist()[0]
    R = np.asarray(logged[("/world", "Transform3D:mat3x3")], np.float64).reshape(3, 3).T  # column-major
    vertices = np.asarray(logged[("/world/scene", "Mesh3D:vertex_positions")], np.float64) @ R.T
    faces = np.asarray(logged[("/world/scene", "Mesh3D:triangle_indices")], np.int64)
    # the floor: the lowest surface; its area-weighted normal (faces oriented either way) is +Z
    z = vertices[faces].mean(axis=1)[:, 2]
    floor = faces[z < z.min() + 0.02]
    a, b, c = (vertices[floor[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    normals *= np.sign(normals[:, 2:3] + 1e-12)
    n = normals.sum(axis=0)
    assert angle_deg(n, [0, 0, 1]) < 3.0
    assert len(floor) > 10
    assert angle_deg(R.T @ [0, 0, 1], truth) < 3.0  # the logged up, back in the input frame, is the truth
