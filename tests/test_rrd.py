"""Rerun recordings as input: files written by the rerun SDK the way Rerun's RGB-D and ARKit examples log a
camera, read back through Rerun's chunk reader; camera / timeline choice, conventions, damage."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import rerun as rr
from roundtrip import ROOM, camera_centre_error, proposal_quality

from loaders import find_loader, open_scan
from loaders.export.rrd import export_rrd
from search3d_rec.errors import InputError


@pytest.fixture(scope="module")
def room():
    return open_scan(ROOM)


@pytest.fixture(scope="module")
def recordings(room, tmp_path_factory):
    out = tmp_path_factory.mktemp("rrd")
    return {
        "jpeg": export_rrd(room, out / "room.rrd"),
        "raw_rub": export_rrd(room, out / "room_rub.rrd", color="raw", depth="f32", camera_xyz="RUB",
                              child_from_parent=True, timelines=("frame",)),
    }


def test_round_trip_jpeg_and_millimetres(room, recordings):
    scan = open_scan(str(recordings["jpeg"]), timeline="frame")
    assert scan.loader == "rrd" and len(scan) == len(room)
    assert camera_centre_error(room, scan) < 1e-3
    for a, b in zip(room.infos, scan.infos, strict=True):
        assert np.allclose(a.cam_to_world, b.cam_to_world, atol=1e-6) and np.allclose(a.K, b.K)
    frame = scan[4]
    assert np.abs(frame.depth - room[4].depth).max() <= 0.0005 + 1e-6
    assert np.abs(frame.color.astype(int) - room[4].color).mean() < 4
    assert scan.infos[1].timestamp == round(1e9 / 30)  # the time timeline's value on the same row


def test_round_trip_raw_metres_rub_child_from_parent(room, recordings):
    scan = open_scan(str(recordings["raw_rub"]))  # one timeline: no option needed
    assert any("RUB → RDF" in c for c in scan.metadata["converted"])
    for a, b in zip(room.infos, scan.infos, strict=True):
        assert np.allclose(a.cam_to_world, b.cam_to_world, atol=1e-6)
    np.testing.assert_array_equal(scan[2].color, room[2].color)
    np.testing.assert_allclose(scan[2].depth, room[2].depth, atol=1e-7)


def test_same_objects_as_the_direct_run(room, recordings):
    direct = proposal_quality(room.with_mesh(None), room)
    got = proposal_quality(open_scan(str(recordings["jpeg"]), timeline="frame"), room)
    assert abs(got[0] - direct[0]) <= 0.02 and abs(got[1] - direct[1]) <= 0.02, (got, direct)


def test_timeline_and_camera_must_be_named_when_ambiguous(recordings, tmp_path, room):
    with pytest.raises(InputError, match=r"2 timelines \(frame, time\).*--opt timeline"):
        open_scan(str(recordings["jpeg"]))
    with pytest.raises(InputError, match="timeline=nope is not a timeline"):
        open_scan(str(recordings["jpeg"]), timeline="nope")
    two = tmp_path / "two.rrd"
    rec = rr.RecordingStream("two-cameras", recording_id="two")
    rec.save(str(two))
    for k, frame in enumerate(room.iter_frames(range(2))):
        rec.set_time("frame", sequence=k)
        for cam in ("/world/left", "/world/right"):
            rec.log(cam, rr.Pinhole(image_from_camera=frame.K, resolution=[160, 120]))
            rec.log(f"{cam}/rgb", rr.Image(frame.color))
            rec.log(f"{cam}/depth", rr.DepthImage(frame.depth, meter=1.0))
    rec.flush()
    rec.disconnect()
    with pytest.raises(InputError, match=r"2 cameras \(/world/left, /world/right\).*--opt camera"):
        open_scan(str(two))
    scan = open_scan(str(two), camera="/world/right")
    assert len(scan) == 2 and scan.infos[0].cam_to_world is None  # no Transform3D: unposed


def test_inspect_lists_the_candidates(recordings, capsys):
    from search3d_rec.cli import main

    assert main(["inspect", str(recordings["jpeg"])]) == 0
    out = capsys.readouterr().out
    assert "cameras (--opt camera=…)" in out and "/world/camera" in out and "frame (sequence)" in out
    assert "runnable: no" in out
    assert main(["inspect", str(recordings["raw_rub"])]) == 0
    out = capsys.readouterr().out
    assert "12 posed" in out and "converted    camera axes RUB → RDF" in out


def test_rgbd_example_layout_pinhole_below_the_camera(room, tmp_path, caplog):
    """Rerun's RGB-D example: Transform3D on /world/camera, Pinhole on /world/camera/image, images below."""
    path = tmp_path / "rgbd.rrd"
    rec = rr.RecordingStream("rgbd", recording_id="rgbd")
    rec.save(str(path))
    for k, frame in enumerate(room.iter_frames(range(3))):
        rec.set_time("time", duration=k / 30)
        T = frame.cam_to_world
        rec.log("/world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log("/world/camera/image", rr.Pinhole(image_from_camera=frame.K, width=160, height=120))
        rec.log("/world/camera/image/rgb", rr.Image(frame.color).compress(jpeg_quality=95))
        rec.log("/world/camera/image/depth", rr.DepthImage((frame.depth * 1000).astype(np.uint16), meter=1000))
    rec.flush()
    rec.disconnect()
    scan = open_scan(str(path))
    assert len(scan) == 3 and scan.metadata["camera"] == "/world/camera/image"
    assert np.allclose(scan.infos[2].cam_to_world, room.infos[2].cam_to_world, atol=1e-6)


def test_detected_by_content_and_damaged_files(recordings, tmp_path, capfd):
    renamed = tmp_path / "recording.bin"
    shutil.copy(recordings["raw_rub"], renamed)
    assert find_loader(str(renamed)).name == "rrd"
    data = recordings["raw_rub"].read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * 0.9)])
    # Rerun's reader refuses a file whose last message is cut off: one line naming the cause
    with pytest.raises(InputError, match=r"cannot read cut.rrd .*cut off or damaged"):
        open_scan(str(cut))
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"RRF2" + bytes(200))
    with pytest.raises(InputError, match="cannot read junk.rrd"):
        open_scan(str(junk))
    assert "RerunWarning" not in capfd.readouterr().err
