"""rosbag2 sqlite3 (.db3, folders) and ROS 1 bags through the shared robot-log layer: round trips written
by rosbags' own writers, a RealSense Viewer layout written message by message with rosbags' typestore,
detection by content, damaged files, and the image-less bag's topic list."""

from __future__ import annotations

import logging
import shutil
import sqlite3

import numpy as np
import pytest
from roundtrip import ROOM, camera_centre_error, proposal_quality

from loaders import find_loader, open_scan
from loaders.export.rosbag import export_rosbag
from search3d_rec.errors import InputError


@pytest.fixture(scope="module")
def room():
    return open_scan(ROOM)


@pytest.fixture(scope="module")
def bags(room, tmp_path_factory):
    out = tmp_path_factory.mktemp("bags")
    return {
        "db3": export_rosbag(room, out / "room.db3"),
        "rosbag2": export_rosbag(room, out / "room_rb2"),
        "bag": export_rosbag(room, out / "room.bag"),
    }


@pytest.mark.parametrize("kind", ["db3", "rosbag2", "bag"])
def test_round_trip_frames_poses_pixels(room, bags, kind):
    scan = open_scan(str(bags[kind]))
    assert scan.loader == ("rosbag1" if kind == "bag" else "rosbag2")
    assert len(scan) == len(room) and scan.pose_source.startswith("tf")
    assert camera_centre_error(room, scan) < 1e-3
    for a, b in zip(room.infos, scan.infos, strict=True):
        assert np.allclose(a.cam_to_world, b.cam_to_world, atol=1e-6) and np.allclose(a.K, b.K)
    for k in (0, len(room) - 1):
        np.testing.assert_array_equal(room[k].color, scan[k].color)
        assert np.abs(room[k].depth - scan[k].depth).max() <= 0.0005 + 1e-6  # millimetre rounding


@pytest.mark.parametrize(
    "kind, options",
    [("db3", dict(compressed=True, compressed_depth="png")), ("bag", dict(compressed=True, compressed_depth="rvl"))],
)
def test_compressed_images_in_bags(room, tmp_path, kind, options):
    path = export_rosbag(room, tmp_path / f"room.{kind}", **options)
    scan = open_scan(str(path))
    assert len(scan) == len(room)
    frame = scan[3]
    assert np.abs(frame.color.astype(int) - room[3].color).mean() < 6  # JPEG
    assert np.abs(frame.depth - room[3].depth).max() <= 0.0005 + 1e-6


def test_same_objects_as_the_direct_run(room, bags):
    """Recall / precision against the ground truth within 0.02 of the direct run, on every bag format."""
    direct = proposal_quality(room.with_mesh(None), room)
    assert direct[0] > 0.5
    for kind, path in bags.items():
        got = proposal_quality(open_scan(str(path)), room)
        assert abs(got[0] - direct[0]) <= 0.02 and abs(got[1] - direct[1]) <= 0.02, (kind, got, direct)


def test_detection_by_content(room, bags, tmp_path):
    for kind, name in (("db3", "rosbag2"), ("bag", "rosbag1")):
        renamed = tmp_path / f"renamed_{kind}.dat"
        shutil.copy(bags[kind], renamed)
        assert find_loader(str(renamed)).name == name
    assert find_loader(str(bags["rosbag2"])).name == "rosbag2"
    from loaders.export.mcap import export_mcap

    log = export_mcap(room.with_infos(room.infos[:2]), tmp_path / "log.mcap")
    renamed = tmp_path / "log.data"
    shutil.copy(log, renamed)
    assert find_loader(str(renamed)).name == "mcap"
    fake = tmp_path / "fake.bag"
    fake.write_bytes(b"not a bag at all\n" * 10)
    with pytest.raises(InputError, match="not a ROS 1 bag"):
        open_scan(str(fake))


def test_inspect_reports_units_conventions_and_container(bags):
    from loaders.robotlog.describe import describe_log
    from loaders.rosbag.reader import index_for_rosbag1

    d = describe_log(index_for_rosbag1(bags["bag"]), bags["bag"])
    chosen = d["chosen"]
    assert d["container"] == "rosbag1" and chosen["frames"] == 12
    assert chosen["depth_units"].startswith("0.001 m") and "optical" in chosen["camera_convention"]
    assert chosen["color_resolution"] == [160, 120] and chosen["depth_resolution"] == [160, 120]


# --- a RealSense Viewer recording, written message by message ---------------------------------------

RS_W, RS_H, RS_DW, RS_DH = 160, 120, 80, 60
BASELINE = 0.15  # colour 15 cm to the right of depth (10× a D435's, so the shift is 5 px at 1.5 m)
BAND = (30, 50)  # depth columns that see the wall
UNITS = 0.0001  # 0.1 mm depth units (a D405-style setting): raw 15000 = 1.5 m


def write_realsense_bag(path, frames=3, units=UNITS, distortion="Brown Conrady"):
    """The topic layout librealsense's recorder writes (ros_writer.cpp), with rosbags' ROS 1 writer."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(stamp_ns):
        return Header(seq=0, stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="")

    def info(w, h, f):
        K = np.array([f, 0, (w - 1) / 2, 0, f, (h - 1) / 2, 0, 0, 1], np.float64)
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(0), height=h, width=w, distortion_model=distortion, D=np.zeros(5), K=K,
            R=np.zeros(9), P=np.zeros(12), binning_x=0, binning_y=0, roi=roi,
        )

    def transform(x):
        V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        return T["geometry_msgs/msg/Transform"](translation=V(x=x, y=0.0, z=0.0), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))

    depth = np.zeros((RS_DH, RS_DW), np.uint16)
    depth[:, BAND[0] : BAND[1]] = round(1.5 / units)
    color = np.zeros((RS_H, RS_W, 3), np.uint8)
    color[:, RS_W // 2 :] = (200, 40, 40)
    with Writer(path) as w:
        def conn(topic, typ):
            return w.add_connection(topic, typ, typestore=ts)

        c = {
            "version": conn("/file_version", "std_msgs/msg/UInt32"),
            "units": conn("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32"),
            "d_info": conn("/device_0/sensor_0/Depth_0/info/camera_info", "sensor_msgs/msg/CameraInfo"),
            "c_info": conn("/device_0/sensor_1/Color_0/info/camera_info", "sensor_msgs/msg/CameraInfo"),
            "d_tf": conn("/device_0/sensor_0/Depth_0/tf/0", "geometry_msgs/msg/Transform"),
            "c_tf": conn("/device_0/sensor_1/Color_0/tf/0", "geometry_msgs/msg/Transform"),
            "depth": conn("/device_0/sensor_0/Depth_0/image/data", "sensor_msgs/msg/Image"),
            "color": conn("/device_0/sensor_1/Color_0/image/data", "sensor_msgs/msg/Image"),
            "meta": conn("/device_0/sensor_0/Depth_0/image/metadata", "diagnostic_msgs/msg/KeyValue"),
        }

        def put(key, msg, t):
            w.write(c[key], t, ts.serialize_ros1(msg, c[key].msgtype))

        put("version", T["std_msgs/msg/UInt32"](data=3), 0)
        put("units", T["std_msgs/msg/Float32"](data=units), 0)
        put("d_info", info(RS_DW, RS_DH, 50.0), 0)
        put("c_info", info(RS_W, RS_H, 100.0), 0)
        put("d_tf", transform(0.0), 0)  # depth is its group's reference
        # librealsense's extrinsics reference → stream: p_colour = p_depth + t, colour BASELINE to the right
        put("c_tf", transform(-BASELINE), 0)
        for k in range(frames):
            t = 1_000_000 + k * 33_333_333
            image = T["sensor_msgs/msg/Image"]
            put("depth", image(header=header(t), height=RS_DH, width=RS_DW, encoding="mono16", is_bigendian=0,
                               step=RS_DW * 2, data=depth.view(np.uint8).ravel()), t)
            put("color", image(header=header(t + 2_000_000), height=RS_H, width=RS_W, encoding="rgb8",
                               is_bigendian=0, step=RS_W * 3, data=color.ravel()), t + 2_000_000)
            put("meta", T["diagnostic_msgs/msg/KeyValue"](key="frame_counter", value=str(k)), t)
    return path


def test_realsense_bag_opens_without_flags(tmp_path, caplog):
    path = write_realsense_bag(tmp_path / "d435.bag")
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_scan(str(path))
    assert scan.loader == "rosbag1" and len(scan) == 3
    meta = scan.metadata
    assert meta["rgb_topic"] == "/device_0/sensor_1/Color_0/image/data"
    assert meta["depth_topic"] == "/device_0/sensor_0/Depth_0/image/data"
    assert meta["depth_aligned"] is False and meta["camera_frame"] == "device_0/sensor_1/Color_0"
    assert any("depth units 0.0001" in c for c in meta["converted"])
    assert all(info.cam_to_world is None for info in scan.infos)  # no motion stream: unposed, KISS-ICP can pose it
    assert any("no poses" in r.message for r in caplog.records)
    frame = scan[0]
    assert frame.depth.shape == (RS_DH, RS_DW) and frame.color.shape == (RS_DH, RS_DW, 3)
    valid = frame.depth[frame.depth > 0]
    assert np.allclose(valid, 1.5, atol=1e-4)  # 15000 × 0.1 mm
    # registered into colour (K: colour's, scaled to 80 × 60): seen from 15 cm further right the band moves
    # left by f·b/z = 50 · 0.15 / 1.5 = 5 px (and −0.25 px for colour's principal point, 39.75 vs 39.5)
    K = scan.infos[0].K
    assert np.allclose(K[0, 0], 50.0) and np.allclose(K[0, 2], 39.75)
    cols = np.flatnonzero(frame.depth[RS_DH // 2] > 0)
    assert abs(cols[0] - (BAND[0] - 5.25)) <= 1 and abs(cols[-1] + 1 - (BAND[1] - 5.25)) <= 1.5, cols  # ±1 px splat


def test_realsense_inverse_brown_conrady_is_accepted(tmp_path):
    scan = open_scan(str(write_realsense_bag(tmp_path / "d455.bag", frames=2, units=0.001,
                                             distortion="Inverse Brown Conrady")))
    assert len(scan) == 2 and np.allclose(scan[1].depth[scan[1].depth > 0], 1.5)


# --- damaged files ---------------------------------------------------------------------------------


def test_bag_cut_mid_chunk_reads_what_is_there(bags, tmp_path, caplog):
    data = bags["bag"].read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_scan(str(cut))
    assert 3 <= len(scan) < 12 and sum(1 for _ in scan) == len(scan)
    damage = [r.message for r in caplog.records if "damaged log" in r.message]
    assert len(damage) == 1 and "cut off" in damage[0] and "re-indexed" in damage[0]


def test_lz4_bag_cut_keeps_complete_blocks(room, tmp_path):
    path = export_rosbag(room, tmp_path / "room_lz4.bag", ros1_compression="lz4")
    data = path.read_bytes()
    cut = tmp_path / "cut_lz4.bag"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    scan = open_scan(str(cut))
    assert 3 <= len(scan) < 12
    np.testing.assert_array_equal(scan[0].color, room[0].color)


def test_bag_with_nothing_readable_is_one_line(bags, tmp_path):
    cut = tmp_path / "head.bag"
    cut.write_bytes(bags["bag"].read_bytes()[:5000])
    with pytest.raises(InputError, match="damaged and no message could be read"):
        open_scan(str(cut))


def test_corrupt_db3_is_read_row_by_row(bags, tmp_path, caplog):
    raw = bytearray(bags["db3"].read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + 8192] = np.random.default_rng(0).integers(0, 256, 8192, dtype=np.uint8).tobytes()
    bad = tmp_path / "corrupt.db3"
    bad.write_bytes(bytes(raw))
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_scan(str(bad))
    assert 8 <= len(scan) <= 12 and sum(1 for _ in scan) == len(scan)
    damage = [r.message for r in caplog.records if "damaged log" in r.message]
    assert len(damage) == 1 and "row by row" in damage[0]


def test_truncated_db3_is_one_line(bags, tmp_path):
    bad = tmp_path / "half.db3"
    bad.write_bytes(bags["db3"].read_bytes()[: bags["db3"].stat().st_size // 2])
    with pytest.raises(InputError, match="not a readable rosbag2 sqlite3 database"):
        open_scan(str(bad))


def test_locked_db3_reads_the_committed_messages(bags, tmp_path, caplog):
    locked = tmp_path / "locked.db3"
    shutil.copy(bags["db3"], locked)
    writer = sqlite3.connect(locked, isolation_level=None)
    try:
        writer.execute("BEGIN EXCLUSIVE")
        writer.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (1, 5, x'00')")
        with caplog.at_level(logging.WARNING, logger="search3d_rec"):
            scan = open_scan(str(locked))
        assert len(scan) == 12 and scan[5].depth.shape == (120, 160)
    finally:
        writer.execute("ROLLBACK")
        writer.close()
    damage = [r.message for r in caplog.records if "damaged log" in r.message]
    assert len(damage) == 1 and "locked" in damage[0]


# --- a bag without images ----------------------------------------------------------------------------


def test_inspect_of_an_image_less_bag_lists_its_topics(tmp_path, capsys):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from search3d_rec.cli import main

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    path = tmp_path / "nav"
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        odom = w.add_connection("/odom_speed", "std_msgs/msg/Float32", typestore=ts)
        for k in range(5):
            w.write(odom, 10 + k, ts.serialize_cdr(T["std_msgs/msg/Float32"](data=float(k)), odom.msgtype))
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/odom_speed" in out and "std_msgs/msg/Float32" in out and "runnable: no" in out


def test_tum_style_ros1_bag_old_tf_leading_slashes_unaligned_float_depth(room, tmp_path):
    """A ROS 1 bag as TUM RGB-D ships them: `tf/tfMessage` on /tf (ROS 1 had no /tf_static), frame ids with
    a leading '/', 32FC1 depth in its own optical frame (registered into colour through TF)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from loaders.export.ros2_messages import ros_camera_info, ros_image, ros_transform
    from loaders.export.rosbag import build_message
    from loaders.tf_tree import make_transform

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf/msg/tfMessage"))
    rgb_to_depth = make_transform([0.025, 0.0, 0.0], [0, 0, 0, 1])  # depth optical frame 2.5 cm to the right
    path = tmp_path / "rgbd_dataset_freiburg1_xyz.bag"
    with Writer(path) as w:
        conns = {}

        def put(topic, typ, msg, t):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(build_message(ts, typ, msg), typ))

        for k, frame in enumerate(room.iter_frames(range(4))):
            t = 1_305_031_102 * 10**9 + k * 33_000_000
            tfs = [ros_transform(t, "/world", "/openni_rgb_optical_frame", frame.cam_to_world),
                   ros_transform(t, "/openni_rgb_optical_frame", "/openni_depth_optical_frame", rgb_to_depth)]
            put("/tf", "tf/msg/tfMessage", {"transforms": tfs}, t)
            h, w_ = frame.depth.shape
            put("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo",
                ros_camera_info(t, "/openni_rgb_optical_frame", frame.K, w_, h), t)
            put("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo",
                ros_camera_info(t, "/openni_depth_optical_frame", frame.K, w_, h), t)
            put("/camera/rgb/image_color", "sensor_msgs/msg/Image",
                ros_image(t, "/openni_rgb_optical_frame", frame.color, "rgb8"), t)
            # the depth image the depth camera 2.5 cm to the right saw is not at hand: a flat 2 m wall
            wall = np.full((h, w_), 2.0, np.float32)
            td = t + (5_000_000 if k == 3 else 0)  # the last depth comes after the last TF sample
            put("/camera/depth/image", "sensor_msgs/msg/Image",
                ros_image(td, "/openni_depth_optical_frame", wall, "32FC1"), td)
    scan = open_scan(str(path))
    # the last depth image is 5 ms after the last TF sample: skipped and counted, never extrapolated
    assert scan.loader == "rosbag1" and len(scan) == 3
    assert scan.metadata["skipped"] == {"no TF from depth to colour": 1}
    assert scan.metadata["world_frame"] == "world" and scan.metadata["depth_aligned"] is False
    assert np.allclose(scan.infos[2].cam_to_world, room.infos[2].cam_to_world, atol=1e-6)
    depth = scan[1].depth
    # registered into colour: still 2 m (a pure sideways shift), and the wall's left edge moved by
    # f·b/z = K[0,0]·0.025/2 px into the image (the depth camera sees further right)
    shift = room.infos[0].K[0, 0] * 0.025 / 2.0
    assert np.allclose(depth[depth > 0], 2.0, atol=1e-5)
    first_valid = int(np.argmax(depth[depth.shape[0] // 2] > 0))
    assert abs(first_valid - shift) <= 1.5, (first_valid, shift)
