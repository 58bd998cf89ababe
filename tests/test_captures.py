"""Capture formats (.sens, .r3d, ARKitScenes, ScanNet++ iPhone, nerfstudio): files written by independent
writers (the formats' own codecs: lzfse, PyAV/H.264, zlib, LZ4, a .sens writer following sensorData.h) read
back with the same poses, intrinsics and pixels; detection by content; damaged files; the procedural room's
objects through each format (slow)."""

from __future__ import annotations

import dataclasses
import json
import logging
import zipfile

import numpy as np
import pytest

from loaders import find_loader, open_scan
from loaders.captures.common import Trajectory, parse_size
from loaders.captures.sens import detect_sens
from loaders.export.captures import (
    Z_UP_TO_Y_UP,
    export_arkitscenes,
    export_nerfstudio,
    export_r3d,
    export_scannetpp_iphone,
    export_sens,
)
from loaders.export.codecs import depth_to_mm
from search3d_rec.errors import FrameReadError, InputError

ROOM = "synthetic:small?seed=1&frames=6&width=64&height=48&objects=2"
I4 = np.eye(4)


@pytest.fixture(scope="module")
def room():
    return open_scan(ROOM)


def _centre_error(scan, room, world=I4) -> float:
    return max(
        float(np.linalg.norm(a.cam_to_world[:3, 3] - (world @ room.infos[a.index].cam_to_world)[:3, 3]))
        for a in scan.infos
    )


def _rotation_error(scan, room, world=I4) -> float:
    return max(
        float(np.abs(a.cam_to_world[:3, :3] - (world @ room.infos[a.index].cam_to_world)[:3, :3]).max())
        for a in scan.infos
    )


# ---------------------------------------------------------------------------------------------- .sens


@pytest.mark.parametrize("color, depth", [("jpeg", "zlib"), ("png", "raw"), ("raw", "zlib")])
def test_sens_round_trip(room, tmp_path, color, depth, caplog):
    path = export_sens(room, tmp_path / "scene0001_00.sens", color=color, depth=depth, lost_tracking=(2,))
    with caplog.at_level(logging.WARNING):
        scan = open_scan(str(path))
    assert scan.loader == "sens" and len(scan) == 5 and [i.index for i in scan.infos] == [0, 1, 3, 4, 5]
    assert any("-inf" in r.message and "1 of 6" in r.message for r in caplog.records)
    assert _centre_error(scan, room) < 1e-6 and _rotation_error(scan, room) < 1e-6
    np.testing.assert_allclose(scan.infos[0].K, room.infos[0].K, atol=1e-4)
    assert scan.mesh is not None and scan.gt is not None and scan.mesh.num_vertices == room.mesh.num_vertices
    note = scan.metadata["input"]
    assert note["frames_in_file"] == 6 and note["valid_poses"] == 5 and note["color_resolution"] == [64, 48]
    frame, truth = scan[1], room[1]
    assert np.abs(frame.depth - depth_to_mm(truth.depth) / 1000).max() < 1e-6  # millimetres, exact
    if color != "jpeg":
        np.testing.assert_array_equal(frame.color, truth.color)


def test_sens_colour_larger_than_depth_is_delivered_at_depth_size(room, tmp_path):
    """ScanNet's layout: 2× colour, depth K from the depth calibration, colour K scaled per axis."""
    big = open_scan("synthetic:small?seed=1&frames=3&width=128&height=96&objects=2")
    path = export_sens(big, tmp_path / "s.sens", depth_size=(64, 48), include_mesh=False)
    for intrinsics in ("color", "depth"):
        scan = open_scan(str(path), intrinsics=intrinsics)
        assert scan.resolution == (64, 48) and scan[0].color.shape == (48, 64, 3)
        np.testing.assert_allclose(scan.infos[0].K[0, 0], big.infos[0].K[0, 0] / 2, rtol=1e-6)
    assert "lacks" in scan.metadata["input"] and scan.mesh is None


def test_sens_truncated_file_keeps_whole_frames(room, tmp_path, caplog):
    path = export_sens(room, tmp_path / "cut.sens", include_mesh=False)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])
    with caplog.at_level(logging.WARNING):
        scan = open_scan(str(path))
    assert 0 < len(scan) < 6
    warnings = [r.message for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "header claims 6" in warnings[0] and "missing" in warnings[0]
    assert all(f.depth.shape == (48, 64) for f in scan)
    path.write_bytes(data[:100])  # inside the header
    with pytest.raises(InputError, match="damaged|short"):
        open_scan(str(path), loader="sens")


def test_sens_detected_by_content_not_name(room, tmp_path):
    path = export_sens(room, tmp_path / "scan.sens", include_mesh=False)
    renamed = path.rename(tmp_path / "capture.bin")
    assert find_loader(str(renamed)).name == "sens"
    (tmp_path / "fake.bin").write_bytes(b"\x04\x00\x00\x00" + b"\xff" * 60)  # version 4, then garbage
    assert not detect_sens(str(tmp_path / "fake.bin"))
    (tmp_path / "fake.sens").write_bytes(b"\x04\x00\x00\x00" + b"\xff" * 60)  # named .sens: its own error
    with pytest.raises(InputError, match="damaged"):
        open_scan(str(tmp_path / "fake.sens"))


# ---------------------------------------------------------------------------------------------- .r3d


def test_r3d_round_trip_in_a_y_up_world(room, tmp_path):
    path = export_r3d(room, tmp_path / "room.r3d", world=Z_UP_TO_Y_UP, depth_size=(32, 24))
    scan = open_scan(str(path))
    assert scan.loader == "r3d" and len(scan) == 6
    assert _centre_error(scan, room, Z_UP_TO_Y_UP) < 1e-6 and _rotation_error(scan, room, Z_UP_TO_Y_UP) < 1e-6
    # colour at its own size, depth registered to it by scaling, K for the colour image
    assert scan.resolution == (64, 48)
    np.testing.assert_allclose(scan.infos[0].K, room.infos[0].K, atol=1e-9)
    frame, truth = scan[2], room[2]
    both = (frame.depth > 0) & (truth.depth > 0)
    assert both.mean() > 0.9 and np.median(np.abs(frame.depth - truth.depth)[both]) < 0.02
    # the camera looks the way the room's camera looks (OpenGL axes converted), and up is +y in this world
    from search3d_rec.gravity import camera_up

    assert camera_up([i.cam_to_world for i in scan.infos])[1] > 0.9
    note = scan.metadata["input"]
    assert note["depth_resolution"] == [32, 24] and any("OpenGL → OpenCV" in c for c in note["converted"])


def test_r3d_low_confidence_depth_is_dropped_unless_kept(room, tmp_path):
    path = export_r3d(room, tmp_path / "conf.r3d", low_confidence=0.3)
    truth = room[0].depth
    default, kept = open_scan(str(path))[0].depth, open_scan(str(path), min_confidence=0)[0].depth
    valid = truth > 0
    assert 0.6 < (default[valid] > 0).mean() < 0.8 and (kept[valid] > 0).mean() == 1.0
    assert np.abs(default - truth)[default > 0].max() < 1e-6  # what is kept is right
    assert np.abs(kept - truth)[valid].max() > 0.2  # the wrong depth is there when asked for
    with pytest.raises(InputError, match="min_confidence"):
        open_scan(str(path), min_confidence=5)


def test_r3d_missing_and_damaged_members(room, tmp_path, caplog):
    path = export_r3d(room, tmp_path / "gaps.r3d", skip_depth=(1, 4))
    with caplog.at_level(logging.WARNING):
        scan = open_scan(str(path))
    assert [i.index for i in scan.infos] == [0, 2, 3, 5]
    warnings = [r.message for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "2 missing depth member" in warnings[0]
    damaged = tmp_path / "bad.r3d"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(damaged, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, b"not lzfse" if name == "rgbd/2.depth" else src.read(name))
    scan = open_scan(str(damaged))
    with pytest.raises(FrameReadError, match="LZFSE"):
        scan[1]
    assert len(list(scan)) == 3 and len(scan.skipped_frames) == 3  # 2 at open, 1 while reading


def test_r3d_detected_by_zip_members(room, tmp_path):
    path = export_r3d(room, tmp_path / "a.r3d")
    assert find_loader(str(path.rename(tmp_path / "capture.zip"))).name == "r3d"
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("readme.txt", "hello")
    assert not find_loader_is(tmp_path / "other.zip", "r3d")
    (tmp_path / "broken.r3d").write_bytes(b"PK\x03\x04" + bytes(100))  # named .r3d: its own error
    with pytest.raises(InputError, match="zip"):
        open_scan(str(tmp_path / "broken.r3d"))
    with zipfile.ZipFile(tmp_path / "nometa.r3d", "w") as z:
        z.writestr("metadata", "{not json")
        z.writestr("rgbd/0.jpg", b"")
    with pytest.raises(InputError, match="metadata"):
        open_scan(str(tmp_path / "nometa.r3d"))


def find_loader_is(path, name) -> bool:
    try:
        return find_loader(str(path)).name == name
    except InputError:
        return False


# ---------------------------------------------------------------------------------------------- ARKitScenes


def test_arkitscenes_round_trip(room, tmp_path):
    folder = export_arkitscenes(room, tmp_path)
    scan = open_scan(str(folder))
    assert scan.loader == "arkitscenes" and len(scan) == 6
    assert _centre_error(scan, room) < 1e-6 and _rotation_error(scan, room) < 1e-6
    np.testing.assert_allclose(scan.infos[3].K, room.infos[3].K, atol=1e-5)
    frame, truth = scan[4], room[4]
    assert np.abs(frame.depth - depth_to_mm(truth.depth) / 1000).max() < 1e-6
    assert scan.infos[1].timestamp - scan.infos[0].timestamp == pytest.approx(
        room.infos[1].timestamp - room.infos[0].timestamp, abs=2e6
    )


def test_arkitscenes_poses_between_trajectory_samples_are_interpolated(room, tmp_path):
    folder = export_arkitscenes(room, tmp_path, traj_every=2)
    scan = open_scan(str(folder))
    sampled = [i for i in scan.infos if i.index % 2 == 0]
    assert _centre_error(scan.with_infos(sampled), room) < 1e-6
    assert any("interpolated" in c for c in scan.metadata["input"]["converted"])
    assert [i.index for i in scan.infos] == [0, 1, 2, 3, 4]  # frame 5 is after the last sample


def test_trajectory_interpolation_is_slerp_and_lerp():
    from scipy.spatial.transform import Rotation

    a, b = np.eye(4), np.eye(4)
    b[:3, :3] = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()
    b[:3, 3] = (1.0, 2.0, 0.0)
    traj = Trajectory(np.array([10.0, 10.2]), [a, b], max_gap_s=0.25)
    T, how = traj.at(10.05)
    assert how == "interpolated"
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec([0, 0, np.pi / 8]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], (0.25, 0.5, 0.0), atol=1e-12)
    assert traj.at(10.2004)[1] == "sample" and traj.at(10.3)[0] is None
    assert Trajectory(np.array([0.0, 1.0]), [a, b], max_gap_s=0.25).at(0.5)[0] is None


# ---------------------------------------------------------------------------------------------- ScanNet++


@pytest.mark.parametrize("depth_format", ["deflate", "lz4", "frame-deflate"])
def test_scannetpp_round_trip(room, tmp_path, depth_format):
    export_scannetpp_iphone(room, tmp_path / "scene", depth_format=depth_format, depth_size=(32, 24), colmap_every=2)
    scan = open_scan(str(tmp_path / "scene"))
    assert scan.loader == "scannetpp" and len(scan) == 6 and scan.metadata["input"]["depth_resolution"] == [32, 24]
    assert _centre_error(scan, room) < 1e-6
    colmap = open_scan(str(tmp_path / "scene" / "iphone"), poses="colmap")
    assert [i.index for i in colmap.infos] == [0, 2, 4]
    assert _centre_error(colmap, room) < 1e-6 and np.allclose(colmap.infos[0].K, room.infos[0].K, atol=1e-6)
    # frames read out of order are the frames read in order (video seeking, depth checkpoints)
    in_order = [(f.color, f.depth) for f in scan]
    for k in (4, 1, 5, 0, 3, 2):
        color, depth = scan.read_pixels(scan.infos[k])
        np.testing.assert_array_equal(color, in_order[k][0])
        np.testing.assert_array_equal(depth, in_order[k][1])
    truth = room[3]
    assert np.abs(in_order[3][0].astype(int) - truth.color).mean() < 6  # H.264 at crf 12
    both = (in_order[3][1] > 0) & (truth.depth > 0)
    assert np.median(np.abs(in_order[3][1] - truth.depth)[both]) < 0.02


def test_scannetpp_cut_depth_stream_keeps_whole_frames(room, tmp_path, caplog):
    iphone = export_scannetpp_iphone(room, tmp_path / "scene", depth_format="lz4")
    data = (iphone / "depth.bin").read_bytes()
    (iphone / "depth.bin").write_bytes(data[: int(len(data) * 0.7)])
    with caplog.at_level(logging.WARNING):
        scan = open_scan(str(iphone))
    assert 2 <= len(scan) < 6
    assert any("missing depth frame" in r.message for r in caplog.records)


# ---------------------------------------------------------------------------------------------- nerfstudio


@pytest.mark.parametrize("per_frame", [False, True])
def test_nerfstudio_round_trip(room, tmp_path, per_frame):
    export_nerfstudio(room, tmp_path / "ns", world=Z_UP_TO_Y_UP, per_frame_intrinsics=per_frame, depth_size=(32, 24))
    for uri in (tmp_path / "ns", tmp_path / "ns" / "transforms.json"):
        scan = open_scan(str(uri))
        assert scan.loader == "nerfstudio" and len(scan) == 6 and scan.resolution == (64, 48)
        assert _centre_error(scan, room, Z_UP_TO_Y_UP) < 1e-6
        np.testing.assert_allclose(scan.infos[2].K, room.infos[2].K, atol=1e-9)


def test_nerfstudio_needs_depth_and_counts_missing_files(room, tmp_path, caplog):
    root = export_nerfstudio(room, tmp_path / "ns")
    (root / "images" / "frame_00003.jpg").unlink()
    with caplog.at_level(logging.WARNING):
        scan = open_scan(str(root))
    assert len(scan) == 5 and any("missing image" in r.message for r in caplog.records)
    doc = json.loads((root / "transforms.json").read_text())
    for f in doc["frames"]:
        f.pop("depth_file_path")
    (root / "transforms.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="depth_file_path"):
        open_scan(str(root))


def test_nerfstudio_distortion_is_undone(room, tmp_path):
    """With k1/k2 in transforms.json a bright spot seen where the lens put it is delivered where the pinhole
    K puts it."""
    import cv2

    root = export_nerfstudio(room, tmp_path / "ns", image_format="png")
    doc = json.loads((root / "transforms.json").read_text())
    K = room.infos[0].K
    dist = np.array([-0.35, 0.1, 0.0, 0.0, 0.0])
    ideal = np.array([6.0, 5.0])  # where the pinhole camera sees the spot
    ray = np.linalg.solve(K, [*ideal, 1.0])
    seen, _ = cv2.projectPoints(ray[None], np.zeros(3), np.zeros(3), K, dist)
    seen = seen.reshape(2)
    assert np.linalg.norm(seen - ideal) > 2.0
    image = np.zeros((48, 64, 3), np.uint8)
    cv2.circle(image, tuple(int(round(v)) for v in seen), 2, (255, 255, 255), -1)
    cv2.imwrite(str(root / doc["frames"][0]["file_path"]), image)
    doc.update(k1=float(dist[0]), k2=float(dist[1]))
    (root / "transforms.json").write_text(json.dumps(doc))
    scan = open_scan(str(root))
    out = scan[0].color[..., 0].astype(float)
    ys, xs = np.nonzero(out > 64)
    centre = np.array([np.average(xs, weights=out[ys, xs]), np.average(ys, weights=out[ys, xs])])
    assert np.linalg.norm(centre - ideal) < 1.0, (centre, ideal, seen)
    assert any("undistorted" in c for c in scan.metadata["input"]["converted"])


# ---------------------------------------------------------------------------------------------- shared rules


def test_delivered_size_rule():
    assert parse_size("auto", (1920, 1440), (256, 192)) == (640, 480)
    assert parse_size("auto", (320, 240), (256, 192)) == (320, 240)
    assert parse_size("depth", (1296, 968), (640, 480)) == (640, 480)
    assert parse_size("800x600", (1920, 1440), (256, 192)) == (800, 600)
    with pytest.raises(InputError, match="WxH"):
        parse_size("big", (10, 10), (10, 10))


def test_colour_and_depth_of_different_fields_of_view_are_refused(room, tmp_path):
    path = export_r3d(room, tmp_path / "a.r3d", depth_size=(32, 32))
    with pytest.raises(InputError, match="aspect"):
        open_scan(str(path))


# ---------------------------------------------------------------------------------------------- the room's objects


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["sens", "r3d", "arkitscenes", "scannetpp", "nerfstudio"])
def test_room_objects_survive_each_format(tmp_path, fmt):
    """Exported, read back, TSDF-fused: the geometric objects score as the direct run in the same world
    (recall/precision vs GT within 0.02) and every camera centre is within 1 mm. y-up worlds get float
    depth (a rotated voxel grid plus millimetre rounding moves a proposal; the rounding itself is covered by
    the z-up formats)."""
    from search3d_rec.eval.proposals import object_scores
    from search3d_rec.eval.transfer import transfer_ground_truth
    from search3d_rec.geometry import fuse_tsdf
    from search3d_rec.gravity import estimate_up
    from search3d_rec.objects import propose_objects

    room = open_scan("synthetic:living_room?seed=3&frames=24&width=160&height=120")
    writers = {
        "sens": (lambda: export_sens(room, tmp_path / "s" / "scene.sens", include_mesh=False), I4),
        "r3d": (lambda: export_r3d(room, tmp_path / "a.r3d", world=Z_UP_TO_Y_UP), Z_UP_TO_Y_UP),
        "arkitscenes": (lambda: export_arkitscenes(room, tmp_path / "ark"), I4),
        "scannetpp": (lambda: export_scannetpp_iphone(room, tmp_path / "spp"), I4),
        "nerfstudio": (lambda: export_nerfstudio(room, tmp_path / "ns", world=Z_UP_TO_Y_UP, depth_format="npy"),
                       Z_UP_TO_Y_UP),
    }
    write, world = writers[fmt]
    gt_vertices = room.mesh.vertices.astype(np.float64) @ world[:3, :3].T + world[:3, 3]

    def score(scan):
        mesh = fuse_tsdf(scan, voxel_size=0.03)
        gravity = estimate_up(mesh, [i.cam_to_world for i in scan.infos])
        props = propose_objects(mesh, "geometric", up=gravity.up, plane_search=gravity.search)
        gt = transfer_ground_truth(gt_vertices, room.gt, mesh.vertices)
        return object_scores(gt.object_instance, props), gravity

    direct = room.with_mesh(None).with_infos(
        [dataclasses.replace(i, cam_to_world=world @ i.cam_to_world) for i in room.infos]
    )
    (r0, p0), _ = score(direct)
    scan = open_scan(str(write()))
    assert scan.loader == fmt and len(scan) == len(room)
    assert _centre_error(scan, room, world) < 1e-3
    (r1, p1), gravity = score(scan)
    assert r0 > 0.5 and abs(r1 - r0) <= 0.02 and abs(p1 - p0) <= 0.02, (r0, p0, r1, p1)
    up = world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    assert float(gravity.up @ up) > 0.99 and gravity.source in ("floor", "z-up input")


def test_writers_leave_no_partial_output(room, tmp_path):
    with pytest.raises(InputError):
        export_scannetpp_iphone(room, tmp_path / "x", depth_format="bogus")
    assert not (tmp_path / "x" / "iphone").exists()


def test_export_and_bench_examples_run(tmp_path, monkeypatch, capsys):
    import runpy
    import sys
    from pathlib import Path

    examples = Path(__file__).resolve().parents[1] / "examples"
    out = tmp_path / "ns"
    monkeypatch.setattr(sys, "argv", ["export_capture.py", "synthetic:small?frames=2&width=48&height=36",
                                      str(out), "--format", "nerfstudio", "--y-up", "--depth-size", "24x18"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(examples / "export_capture.py"), run_name="__main__")
    assert done.value.code == 0 and "OpenGL → OpenCV" in capsys.readouterr().out
    assert len(open_scan(str(out))) == 2
    monkeypatch.setattr(sys, "argv", ["bench_capture_read.py", "--frames", "4", "--width", "64", "--height", "48",
                                      "--room", "small"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(examples / "bench_capture_read.py"), run_name="__main__")
    text = capsys.readouterr().out
    assert done.value.code == 0 and text.count("\n") >= 8 and ".sens" in text and "nerfstudio" in text


def test_inspect_says_what_a_capture_holds_and_what_was_converted(room, tmp_path, capsys):
    from search3d_rec.cli import main

    path = export_r3d(room, tmp_path / "room.r3d", world=Z_UP_TO_Y_UP, depth_size=(32, 24))
    assert main(["--quiet", "inspect", str(path)]) == 0
    out = capsys.readouterr().out
    for words in ("Record3D .r3d: 6 frames in the file, 6 with a valid pose", "colour 64x48, depth 32x24",
                  "float32 metres", "OpenGL camera", "OpenGL → OpenCV", "lacks       mesh"):
        assert words in out, (words, out)
    assert main(["--quiet", "inspect", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["metadata"]["input"]["delivered_resolution"] == [64, 48]


def test_sens_reads_scannets_own_annotation_beside_it(room, tmp_path):
    """`<scene>.aggregation.json` + `_vh_clean_2.0.010000.segs.json` written as ScanNet lays them out."""
    path = export_sens(room, tmp_path / "scene0002_00.sens")
    (tmp_path / "scene0002_00_gt.npz").unlink()
    gt = room.gt
    structure = gt.object_instance < 0
    seg = np.where(structure, 10_000 + gt.object_class, gt.object_instance + 1)
    (tmp_path / "scene0002_00_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"sceneId": "scene0002_00", "segIndices": seg.tolist()})
    )
    groups = []
    for k, s in enumerate(np.unique(seg)):
        v = int(np.flatnonzero(seg == s)[0])
        groups.append({"id": k, "objectId": k, "label": gt.object_labels[gt.object_class[v]], "segments": [int(s)]})
    (tmp_path / "scene0002_00.aggregation.json").write_text(json.dumps({"segGroups": groups}))
    scan = open_scan(str(path))
    assert scan.gt is not None and scan.gt.part_labels == []
    read = scan.gt
    assert set(read.object_labels) == {gt.object_labels[c] for c in np.unique(gt.object_class)}
    names = np.array(read.object_labels)[read.object_class]
    np.testing.assert_array_equal(names, np.array(gt.object_labels)[gt.object_class])
    np.testing.assert_array_equal(read.object_instance < 0, structure)
    for i in np.unique(gt.object_instance[~structure]):  # one read object per true object, and only it
        assert np.unique(read.object_instance[gt.object_instance == i]).size == 1
    assert np.unique(read.object_instance[~structure]).size == np.unique(gt.object_instance[~structure]).size


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["sens", "r3d", "arkitscenes", "scannetpp", "nerfstudio"])
def test_run_on_each_format_finds_objects_floor_down(tmp_path, fmt, capsys):
    """`search3d-rec run FILE --query ...` on each format: exit 0, objects, the floor found below."""
    from search3d_rec.cli import main

    room = open_scan("synthetic:living_room?seed=0&width=160&height=120&frames=30")
    paths = {
        "sens": lambda: export_sens(room, tmp_path / "scene.sens", include_mesh=False, depth_size=(80, 60)),
        "r3d": lambda: export_r3d(room, tmp_path / "room.r3d", world=Z_UP_TO_Y_UP, depth_size=(80, 60)),
        "arkitscenes": lambda: export_arkitscenes(room, tmp_path / "ark"),
        "scannetpp": lambda: export_scannetpp_iphone(room, tmp_path / "spp", depth_size=(80, 60)),
        "nerfstudio": lambda: export_nerfstudio(room, tmp_path / "ns", world=Z_UP_TO_Y_UP),
    }
    path = paths[fmt]()
    code = main(["--quiet", "run", str(path), "--query", "wooden", "--encoder", "demo", "--out",
                 str(tmp_path / "run.rrd"), "--scene-out", str(tmp_path / "scene.s3d"), "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    summary = doc["summary"]
    assert summary["objects"] >= 3 and doc["queries"][0]["hits"]
    world_up = (Z_UP_TO_Y_UP if fmt in ("r3d", "nerfstudio") else I4)[:3, 2]
    assert np.dot(summary["up"], world_up) > 0.99 and summary["up_source"] in ("floor", "z-up input")


@pytest.mark.parametrize("option", [{"size": 640}, {"size": "0x0"}, {"max_frames": "abc"}, {"stride": 0},
                                    {"fps": 0}, {"intrinsics": "both"}])
def test_hostile_options_are_input_errors(room, tmp_path, option):
    path = tmp_path / "s.sens"
    if not path.exists():
        export_sens(room, path, include_mesh=False)
    with pytest.raises(InputError):
        open_scan(str(path), **option)
