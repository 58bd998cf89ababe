"""MCAP loader: decoding, pairing, TF poses, topic choice, registration, bad input (one fixture per case)."""

import logging
import struct

import cv2
import numpy as np
import pytest

from loaders import open_scan
from loaders.export.codecs import encode_compressed_depth, encode_png, rvl_encode
from loaders.export.mcap import export_mcap
from loaders.export.ros2_messages import (
    Ros2LogWriter,
    ros_camera_info,
    ros_image,
    ros_pose_stamped,
    ros_tf,
    ros_transform,
)
from loaders.mcap.describe import describe_mcap
from loaders.mcap.reader import open_mcap
from loaders.robotlog.decode import (
    decode_compressed,
    decode_compressed_depth,
    decode_raw,
    parse_compressed_format,
    rvl_decode,
)
from loaders.robotlog.topics import associate, namespace
from loaders.tf_tree import make_transform
from search3d_rec.atomic import atomic_output
from search3d_rec.errors import InputError

S = 1_000_000_000
T0 = 1_700_000_000 * S
W, H = 160, 120
K = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])
OPTICAL = "cam_optical"


def pose(k: int) -> np.ndarray:
    """A camera moving along x and turning about its y axis."""
    return make_transform([0.1 * k, 0.02 * k, 0.0], [0, np.sin(np.deg2rad(k)), 0, np.cos(np.deg2rad(k))])


def color(k: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    return np.stack([(u + 10 * k) % 256, (v * 2) % 256, np.full_like(u, 40 * k % 256)], -1).astype(np.uint8)


def depth(k: int) -> np.ndarray:
    d = np.full((H, W), 2.0 + 0.1 * k, np.float32)
    d[:10, :20] = 0.0  # an invalid corner
    return d


def write_log(
    path,
    n=4,
    *,
    color_topic="/cam/color/image_raw",
    color_enc="rgb8",
    depth_topic="/cam/aligned_depth_to_color/image_raw",
    info_topic="/cam/color/camera_info",
    image_frame=OPTICAL,
    tf_frames=None,
    tf_child=OPTICAL,
    tf=True,
    depth_delay=0,
    compression="zstd",
    chunk_size=1 << 20,
    extra=None,
):
    """A small ROS 2 log: colour, aligned 16UC1 depth, camera info, /tf map → cam_optical."""
    with atomic_output(path) as f:
        w = Ros2LogWriter(f, chunk_size=chunk_size, compression=compression)
        for k in range(n):
            t = T0 + k * S // 30
            if tf and (tf_frames is None or k in tf_frames):
                w.write(
                    "/tf", "tf2_msgs/msg/TFMessage", ros_tf([ros_transform(t, "map", tf_child, pose(k))]), t
                )
            if info_topic:
                w.write(info_topic, "sensor_msgs/msg/CameraInfo", ros_camera_info(t, image_frame, K, W, H), t)
            if color_topic:
                pixels = color(k) if color_enc == "rgb8" else np.zeros((H, W * 2), np.uint8)
                w.write(color_topic, "sensor_msgs/msg/Image", ros_image(t, image_frame, pixels, color_enc), t)
            mm = np.round(depth(k) * 1000).astype(np.uint16)
            td = t + depth_delay
            w.write(depth_topic, "sensor_msgs/msg/Image", ros_image(td, image_frame, mm, "16UC1"), td)
            if extra:
                extra(w, k, t)
        w.finish()
    return path


# --- decoding ------------------------------------------------------------------------------------


def test_raw_encodings_padding_and_endianness():
    rgb = color(1)
    step = W * 3 + 7  # padded rows
    padded = np.zeros((H, step), np.uint8)
    padded[:, : W * 3] = rgb.reshape(H, -1)
    assert np.array_equal(decode_raw("rgb8", W, H, step, padded.tobytes())[1], rgb)
    assert np.array_equal(decode_raw("bgr8", W, H, 0, rgb[..., ::-1].tobytes())[1], rgb)
    rgba = np.dstack([rgb, np.full((H, W), 9, np.uint8)])
    assert np.array_equal(decode_raw("rgba8", W, H, 0, rgba.tobytes())[1], rgb)
    assert np.array_equal(decode_raw("bgra8", W, H, 0, rgba[..., [2, 1, 0, 3]].copy().tobytes())[1], rgb)
    grey = decode_raw("mono8", W, H, 0, rgb[..., 0].copy().tobytes())[1]
    assert grey.shape == (H, W, 3) and np.array_equal(grey[..., 1], rgb[..., 0])

    mm = np.arange(H * W, dtype=np.uint16).reshape(H, W)
    role, d = decode_raw("16UC1", W, H, W * 2, mm.astype(">u2").tobytes(), bigendian=True)
    assert role == "depth" and d.dtype == np.float32 and np.array_equal(d, mm.astype(np.float32) / 1000)
    f = np.full((2, 3), 1.5, np.float32)
    f[0, 0], f[0, 1], f[1, 2] = np.nan, np.inf, -np.inf
    d = decode_raw("32FC1", 3, 2, 12, f.tobytes())[1]
    assert d[0, 0] == d[0, 1] == d[1, 2] == 0 and d[1, 0] == 1.5


def test_compressed_formats_and_colour():
    assert parse_compressed_format("rgb8; jpeg compressed bgr8") == ("image", "rgb8", "jpeg")
    assert parse_compressed_format("jpeg") == ("image", "", "jpeg")
    assert parse_compressed_format("16UC1; compressedDepth") == ("compressedDepth", "16UC1", "png")
    assert parse_compressed_format("32FC1; compressedDepth rvl") == ("compressedDepth", "32FC1", "rvl")
    rgb = color(2)
    role, out = decode_compressed("png", encode_png(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)))
    assert role == "color" and np.array_equal(out, rgb)


def test_compressed_depth_32fc1_inverse_depth():
    a, b = 10100.0, -1009.0  # z0 = 100, depth_max = 10 m
    q = np.array([[0, 1, 9091], [3000, 65535, 42]], np.uint16)
    data = struct.pack("<iff", 0, a, b) + encode_png(q)
    d = decode_compressed_depth("32FC1", "png", data)
    expected = np.where(q > 0, a / (q.astype(np.float64) - b), 0)
    np.testing.assert_allclose(d, expected, rtol=1e-6)
    assert d[0, 0] == 0 and d[0, 2] == pytest.approx(1.0, rel=1e-4)
    # through the encoder: quantisation error stays within ≈ 5.8e-4 relative up to 5.8 m
    truth = np.linspace(0.3, 5.8, 400, dtype=np.float32).reshape(20, 20)
    blob, fmt = encode_compressed_depth(truth, "32FC1", "png")
    role, back = decode_compressed(fmt, blob)
    assert role == "depth" and np.max(np.abs(back - truth) / truth) < 5.8e-4


@pytest.mark.parametrize("case", ["random", "all_zero", "starts_nonzero", "ends_zero", "wraps"])
def test_rvl_round_trip(case):
    rng = np.random.default_rng(3)
    v = rng.integers(0, 65536, size=5000).astype(np.uint16)
    v[rng.random(5000) < 0.3] = 0
    v[100:400] = 0
    if case == "all_zero":
        v[:] = 0
    elif case == "starts_nonzero":
        v[0] = 7
    elif case == "ends_zero":
        v[-50:] = 0
    elif case == "wraps":
        v = np.tile(np.array([1, 65535, 2, 40000, 3], np.uint16), 100)
    assert np.array_equal(rvl_decode(rvl_encode(v), v.size), v)


def test_rvl_compressed_depth_message():
    truth = depth(3)
    blob, fmt = encode_compressed_depth(truth, "16UC1", "rvl")
    assert fmt == "16UC1; compressedDepth rvl"
    assert np.array_equal(decode_compressed(fmt, blob)[1], np.round(truth * 1000) / np.float32(1000))


def test_associate_is_greedy_by_time_difference_and_uses_each_once():
    ms = 1_000_000
    assert associate(np.array([0, 10]) * ms, np.array([4, 9]) * ms, 6 * ms) == [(0, 0), (1, 1)]
    assert associate(np.array([0, 5]) * ms, np.array([4]) * ms, 10 * ms) == [(1, 0)]
    assert associate(np.array([0]), np.array([20 * ms]), 20 * ms) == []  # strictly closer than the tolerance


def test_namespace():
    assert namespace("/camera/color/image_raw/compressed") == ["camera", "color"]
    assert namespace("/camera/aligned_depth_to_color/camera_info") == ["camera", "aligned_depth_to_color"]


# --- whole logs ----------------------------------------------------------------------------------


def test_basic_log_frames_poses_intrinsics(tmp_path):
    scan = open_scan(str(write_log(tmp_path / "a.mcap", depth_delay=4_000_000)))
    assert scan.loader == "mcap" and len(scan) == 4 and scan.pose_source.startswith("tf (map")
    for k, frame in enumerate(scan):
        assert frame.timestamp == T0 + k * S // 30
        np.testing.assert_allclose(frame.cam_to_world, pose(k), atol=1e-12)
        np.testing.assert_array_equal(frame.K, K)
        assert np.array_equal(frame.color, color(k))
        assert np.array_equal(frame.depth, np.round(depth(k) * 1000) / np.float32(1000))


def test_real_redwood_frames_multi_link_tf(tmp_path, redwood_dir):
    source = open_scan(str(redwood_dir))
    path = export_mcap(source, tmp_path / "redwood.mcap", compressed=True, depth_delay_ns=4_000_000)
    scan = open_mcap(str(path), sync_tolerance=0.01)
    assert len(scan) == 5 and scan.metadata["world_frame"] == "map"
    for a, b in zip(source.infos, scan.infos, strict=True):
        assert np.max(np.abs(a.cam_to_world - b.cam_to_world)) < 1e-6
        np.testing.assert_allclose(b.K, a.K)

    def photometric(f0, f4, T_4_0):
        """Mean |grey difference| of frame 0 pixels reprojected into frame 4."""
        v, u = np.nonzero(f0.depth > 0)
        z = f0.depth[v, u]
        p = np.stack([(u - K0[0, 2]) / K0[0, 0] * z, (v - K0[1, 2]) / K0[1, 1] * z, z])
        q = T_4_0[:3, :3] @ p + T_4_0[:3, 3:4]
        u4 = np.round(K0[0, 0] * q[0] / q[2] + K0[0, 2]).astype(int)
        v4 = np.round(K0[1, 1] * q[1] / q[2] + K0[1, 2]).astype(int)
        ok = (q[2] > 0) & (u4 >= 0) & (u4 < f0.width) & (v4 >= 0) & (v4 < f0.height)
        g0 = cv2.cvtColor(f0.color, cv2.COLOR_RGB2GRAY).astype(float)
        g4 = cv2.cvtColor(f4.color, cv2.COLOR_RGB2GRAY).astype(float)
        return np.mean(np.abs(g0[v[ok], u[ok]] - g4[v4[ok], u4[ok]]))

    f0, f4 = scan[0], scan[4]
    K0 = f0.K
    with_poses = photometric(f0, f4, f4.world_to_cam @ f0.cam_to_world)
    identity = photometric(f0, f4, np.eye(4))
    assert with_poses < 0.5 * identity


def test_auto_detection_prefers_aligned_depth_and_describes(tmp_path):
    def extra(w, k, t):
        w.write(
            "/cam/infra1/image_rect_raw",
            "sensor_msgs/msg/Image",
            ros_image(t, "cam_infra1", color(k)[..., 0], "mono8"),
            t,
        )
        mm = np.round(depth(k) * 1000).astype(np.uint16)
        w.write(
            "/cam/depth/image_rect_raw", "sensor_msgs/msg/Image", ros_image(t, "cam_depth", mm, "16UC1"), t
        )
        w.write("/other/color/image_raw", "sensor_msgs/msg/Image", ros_image(t, OPTICAL, color(k), "rgb8"), t)

    path = write_log(tmp_path / "many.mcap", n=6, color_topic="/cam/color/image_raw", extra=extra)
    info = describe_mcap(path)
    chosen = info["chosen"]
    assert chosen["rgb_topic"] == "/cam/color/image_raw"
    assert chosen["depth_topic"] == "/cam/aligned_depth_to_color/image_raw"
    assert chosen["camera_info_topic"] == "/cam/color/camera_info" and chosen["world_frame"] == "map"
    assert chosen["frames"] == 6 and chosen["depth_aligned"]
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/tf"]["count"] == 6 and topics["/cam/depth/image_rect_raw"]["role"] == "depth"
    assert topics["/cam/color/image_raw"]["rate_hz"] == pytest.approx(30.0, rel=0.01)
    assert info["tf_frames"] == ["cam_optical", "map"]
    # overrides
    scan = open_mcap(
        str(path),
        rgb_topic="/other/color/image_raw",
        depth_topic="/cam/aligned_depth_to_color/image_raw",
        camera_info_topic="/cam/color/camera_info",
    )
    assert scan.metadata["rgb_topic"] == "/other/color/image_raw"


def test_unaligned_depth_is_registered_into_the_colour_camera(tmp_path):
    baseline = make_transform([0.05, 0, 0], [0, 0, 0, 1])  # depth camera 5 cm to the right of colour

    def extra(w, k, t):
        if k == 0:
            w.write(
                "/tf_static",
                "tf2_msgs/msg/TFMessage",
                ros_tf([ros_transform(t, "/" + OPTICAL, "cam_depth_optical", baseline)]),
                t,
            )
        mm = np.full((H, W), 2000, np.uint16)  # a wall 2 m away, parallel to the image plane
        w.write(
            "/cam/depth/image_rect_raw",
            "sensor_msgs/msg/Image",
            ros_image(t, "cam_depth_optical", mm, "16UC1"),
            t,
        )
        w.write(
            "/cam/depth/camera_info",
            "sensor_msgs/msg/CameraInfo",
            ros_camera_info(t, "cam_depth_optical", K, W, H),
            t,
        )

    path = write_log(
        tmp_path / "unaligned.mcap", depth_topic="/cam/aligned_depth_to_color/ignored", extra=extra
    )
    scan = open_mcap(str(path), depth_topic="/cam/depth/image_rect_raw")
    assert (
        not scan.metadata["depth_aligned"] and scan.metadata["depth_info_topic"] == "/cam/depth/camera_info"
    )
    d = scan[1].depth
    # shifted by fx · baseline / z = 2.5 px: the left 2 columns are unseen, no holes elsewhere
    assert np.all(d[:, 2:] == 2.0) and np.all(d[:, :2] == 0)


def test_distorted_calibration_is_undistorted_into_P(tmp_path):
    D = [-0.2, 0.05, 0.001, 0.0, 0.0]
    P = np.hstack([K * [[0.9], [0.9], [1]], np.zeros((3, 1))])

    def extra(w, k, t):
        w.write(
            "/cam/color/camera_info",
            "sensor_msgs/msg/CameraInfo",
            ros_camera_info(t, OPTICAL, K, W, H, D=D, P=P),
            t,
        )

    path = write_log(tmp_path / "distorted.mcap", info_topic=None, extra=extra)
    scan = open_mcap(str(path))
    frame = scan[2]
    np.testing.assert_allclose(frame.K, P[:, :3])
    expected = cv2.undistort(cv2.cvtColor(color(2), cv2.COLOR_RGB2BGR), K, np.array(D), None, P[:, :3])
    diff = np.abs(frame.color.astype(int) - cv2.cvtColor(expected, cv2.COLOR_BGR2RGB).astype(int))
    assert np.mean(diff[10:-10, 10:-10]) < 2.0
    assert not np.array_equal(frame.color, color(2))


def test_pose_topics_without_tf(tmp_path):
    # Odometry odom → base_link plus a static mount: poses compose through the mount
    mount = make_transform([0.1, 0, 0.5], [0.5, -0.5, 0.5, -0.5])

    def odom_extra(w, k, t):
        if k == 0:
            w.write(
                "/tf_static",
                "tf2_msgs/msg/TFMessage",
                ros_tf([ros_transform(t, "base_link", OPTICAL, mount)]),
                t,
            )
        body = pose(k) @ np.linalg.inv(mount)
        msg = ros_pose_stamped(t, "odom", body)
        msg = {
            "header": msg["header"],
            "child_frame_id": "base_link",
            "pose": {"pose": msg["pose"], "covariance": [0.0] * 36},
            "twist": {
                "twist": {"linear": {"x": 0, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": 0}},
                "covariance": [0.0] * 36,
            },
        }
        w.write("/odom", "nav_msgs/msg/Odometry", msg, t)

    scan = open_mcap(str(write_log(tmp_path / "odom.mcap", tf=False, extra=odom_extra)))
    assert scan.pose_source.startswith("pose_topic:/odom (odom")
    for k, info in enumerate(scan.infos):
        np.testing.assert_allclose(info.cam_to_world, pose(k), atol=1e-9)

    # PoseStamped of the camera itself, no TF at all; named explicitly
    def pose_extra(w, k, t):
        w.write("/slam/pose", "geometry_msgs/msg/PoseStamped", ros_pose_stamped(t, "/world", pose(k)), t)

    scan = open_mcap(
        str(write_log(tmp_path / "pose.mcap", tf=False, extra=pose_extra)), pose_topic="/slam/pose"
    )
    assert scan.metadata["world_frame"] == "world"
    np.testing.assert_allclose(scan.infos[3].cam_to_world, pose(3), atol=1e-9)


def test_rosbag2_split_directory_is_one_input(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: mcap\n")
    write_log(bag / "bag_0.mcap", n=3)  # bag_1 continues the recording 3 frames later

    with atomic_output(bag / "bag_1.mcap") as f:
        w = Ros2LogWriter(f)
        for k in range(3, 6):
            t = T0 + k * S // 30
            w.write("/tf", "tf2_msgs/msg/TFMessage", ros_tf([ros_transform(t, "map", OPTICAL, pose(k))]), t)
            w.write(
                "/cam/color/camera_info",
                "sensor_msgs/msg/CameraInfo",
                ros_camera_info(t, OPTICAL, K, W, H),
                t,
            )
            w.write(
                "/cam/color/image_raw", "sensor_msgs/msg/Image", ros_image(t, OPTICAL, color(k), "rgb8"), t
            )
            w.write(
                "/cam/aligned_depth_to_color/image_raw",
                "sensor_msgs/msg/Image",
                ros_image(t, OPTICAL, np.round(depth(k) * 1000).astype(np.uint16), "16UC1"),
                t,
            )
        w.finish()
    scan = open_scan(str(bag))
    assert scan.loader == "mcap" and len(scan) == 6
    assert [i.timestamp for i in scan.infos] == [T0 + k * S // 30 for k in range(6)]
    assert np.array_equal(scan[4].color, color(4))
    np.testing.assert_allclose(scan.infos[4].cam_to_world, pose(4), atol=1e-12)


# --- bad input: one fixture per case ---------------------------------------------------------------


@pytest.fixture
def not_mcap(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("this is a text file\n")
    return p


def test_not_an_mcap(not_mcap):
    with pytest.raises(InputError, match="is not an MCAP file"):
        open_scan(str(not_mcap))


@pytest.fixture
def truncated_log(tmp_path):
    p = write_log(tmp_path / "cut.mcap", n=6, chunk_size=1)  # one chunk per message
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * 0.6)])
    return p


def test_truncated_file_reads_what_is_readable(truncated_log, caplog):
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_mcap(str(truncated_log))
    assert 0 < len(scan) < 6
    assert np.array_equal(scan[0].color, color(0))
    assert any("truncated at byte" in r.message and "trailing bytes" in r.message for r in caplog.records)


@pytest.fixture
def crc_error_log(tmp_path):
    from mcap.reader import make_reader

    p = write_log(tmp_path / "crc.mcap", n=5, chunk_size=1, compression="none")
    with open(p, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    target = chunks[len(chunks) // 2]  # a chunk in the middle
    data = bytearray(p.read_bytes())
    data[target.chunk_start_offset + target.chunk_length - 20] ^= 0xFF  # flip a byte of its message data
    p.write_bytes(bytes(data))
    return p


def test_crc_error_skips_the_chunk(crc_error_log, caplog):
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_mcap(str(crc_error_log))
    assert len(scan) >= 3
    assert any("failed their CRC" in r.message for r in caplog.records)
    assert "1 chunk(s)" in scan.metadata["damage"]


@pytest.fixture
def no_image_log(tmp_path):
    """TF and camera info, but no images."""
    path = tmp_path / "noimg.mcap"
    with atomic_output(path) as f:
        w = Ros2LogWriter(f)
        for k in range(3):
            t = T0 + k * S
            w.write(
                "/tf", "tf2_msgs/msg/TFMessage", ros_tf([ros_transform(t, "map", "base_link", pose(k))]), t
            )
            w.write(
                "/cam/color/camera_info",
                "sensor_msgs/msg/CameraInfo",
                ros_camera_info(t, OPTICAL, K, W, H),
                t,
            )
        w.finish()
    return path


def test_no_image_topic_lists_topics(no_image_log):
    with pytest.raises(
        InputError,
        match=r"no image topics.*topics present: /cam/color/camera_info, /tf",
    ):
        open_mcap(str(no_image_log))
    assert "no image topics" in describe_mcap(no_image_log)["problem"]


@pytest.fixture
def no_camera_info_log(tmp_path):
    return write_log(tmp_path / "noinfo.mcap", info_topic=None)


def test_depth_without_camera_info(no_camera_info_log):
    with pytest.raises(InputError, match="no CameraInfo/CameraCalibration for /cam/color/image_raw"):
        open_mcap(str(no_camera_info_log))


@pytest.fixture
def tf_gaps_log(tmp_path):
    return write_log(tmp_path / "gaps.mcap", n=6, tf_frames={1, 2, 3, 4})


def test_tf_missing_for_some_frames_is_skipped_and_counted(tf_gaps_log, caplog):
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_mcap(str(tf_gaps_log))
    assert len(scan) == 4 and scan.metadata["skipped"] == {"no TF at the colour stamp": 2}
    assert [i.timestamp for i in scan.infos] == [T0 + k * S // 30 for k in (1, 2, 3, 4)]
    assert sum("skipped 2 colour frame(s): 2 no TF" in r.message for r in caplog.records) == 1


@pytest.fixture
def tf_unconnected_log(tmp_path):
    return write_log(tmp_path / "unconnected.mcap", tf_child="base_link")


def test_tf_never_connects_the_camera(tf_unconnected_log):
    with pytest.raises(
        InputError, match=r"TF never connects the camera frame 'cam_optical'.*frames: base_link, map"
    ):
        open_mcap(str(tf_unconnected_log))


@pytest.fixture
def unsupported_encoding_log(tmp_path):
    return write_log(tmp_path / "yuv.mcap", color_enc="nv21")


def test_unsupported_encoding_is_named(unsupported_encoding_log):
    with pytest.raises(InputError, match="unsupported image encoding 'nv21'"):
        open_mcap(str(unsupported_encoding_log))


def test_unknown_option_and_tight_sync(tmp_path):
    path = write_log(tmp_path / "sync.mcap", depth_delay=4_000_000)
    with pytest.raises(InputError, match="unknown option"):
        open_mcap(str(path), rgb="x")
    with pytest.raises(InputError, match="no colour/depth pairs within 2 ms"):
        open_mcap(str(path), sync_tolerance=0.002)


def test_rectified_topic_uses_P_and_calibration_size_is_scaled(tmp_path):
    P = np.hstack([K * [[1.1], [1.1], [1]], np.zeros((3, 1))])

    def extra(w, k, t):  # calibrated at twice the image size, with distortion a rectified topic ignores
        big = K * [[2], [2], [1]]
        Pbig = P * [[2], [2], [1]]
        info = ros_camera_info(t, OPTICAL, big, 2 * W, 2 * H, D=[0.1, 0, 0, 0, 0], P=Pbig)
        w.write("/cam/color/camera_info", "sensor_msgs/msg/CameraInfo", info, t)

    path = write_log(
        tmp_path / "rect.mcap", color_topic="/cam/color/image_rect_color", info_topic=None, extra=extra
    )
    scan = open_mcap(str(path))
    np.testing.assert_allclose(scan.infos[0].K, P[:, :3])
    assert np.array_equal(scan[0].color, color(0))  # no undistortion on a rectified topic


def test_pointcloud2_xyz():
    from types import SimpleNamespace

    from loaders.robotlog.pointcloud import pointcloud2_xyz

    pts = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("i", "<u1"), ("pad", "V3")])
    pts["x"], pts["y"], pts["z"] = [1, 2, np.nan], [4, 5, 6], [7, 8, 9]
    fields = [SimpleNamespace(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("xyz")]
    msg = SimpleNamespace(
        height=1, width=3, fields=fields, is_bigendian=False, point_step=16, row_step=48, data=pts.tobytes()
    )
    np.testing.assert_array_equal(pointcloud2_xyz(msg), [[1, 4, 7], [2, 5, 8]])


@pytest.mark.parametrize(
    "model,D",
    [
        ("plumb_bob", [-0.2, 0.05, 0.001, -0.002, 0.0]),
        ("rational_polynomial", [-0.2, 0.05, 0.001, -0.002, 0.01, 0.1, 0.0, 0.01]),
        ("equidistant", [0.1, -0.02, 0.003, 0.0]),
    ],
)
def test_undistort_maps_sample_the_distorted_image(model, D):
    from loaders.robotlog.undistort import undistort_maps

    newK = K * [[0.8], [0.8], [1]]
    map_x, map_y = undistort_maps(K, np.array(D), model, (W, H), newK)
    u, v = 30, 100  # an output (undistorted) pixel → where it is in the distorted image
    x = np.array([[[(u - newK[0, 2]) / newK[0, 0], (v - newK[1, 2]) / newK[1, 1]]]])
    if model == "equidistant":
        expected = cv2.fisheye.distortPoints(x, K, np.array(D))[0, 0]
    else:
        pts = np.array([[x[0, 0, 0], x[0, 0, 1], 1.0]])
        expected = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, np.array(D))[0][0, 0]
    np.testing.assert_allclose([map_x[v, u], map_y[v, u]], expected, atol=1e-2)
    with pytest.raises(InputError, match="unsupported distortion model 'mei'"):
        undistort_maps(K, np.zeros(5), "mei", (W, H), newK)


def test_lz4_chunks(tmp_path):
    scan = open_mcap(str(write_log(tmp_path / "lz4.mcap", compression="lz4")))
    assert len(scan) == 4 and np.array_equal(scan[3].color, color(3))


def test_foxglove_transform_sent_once_holds(tmp_path):
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    from loaders.tf_tree import split_transform

    def transform(t_ns, parent, child, T):
        stamp = Timestamp()
        stamp.FromNanoseconds(t_ns)
        tr = FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child)
        t, q = split_transform(T)
        tr.translation.x, tr.translation.y, tr.translation.z = t
        tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w = q
        return tr, stamp

    mount = make_transform([0, 0, 1], [0.5, -0.5, 0.5, -0.5])
    path = tmp_path / "fox.mcap"
    with atomic_output(path) as f:
        w = Writer(f)
        for k in range(4):
            t = T0 + k * S // 30
            if k == 0:  # the camera mount, sent once on the same topic as the moving base
                w.write_message("/tf", transform(t, "base", OPTICAL, mount)[0], log_time=t, publish_time=t)
            tr, stamp = transform(t, "world", "base", pose(k) @ np.linalg.inv(mount))
            w.write_message("/tf", tr, log_time=t, publish_time=t)
            cal = CameraCalibration(
                timestamp=stamp,
                frame_id=OPTICAL,
                width=W,
                height=H,
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=K.ravel().tolist(),
                P=np.hstack([K, np.zeros((3, 1))]).ravel().tolist(),
            )
            w.write_message("/cam/calibration", cal, log_time=t, publish_time=t)
            for topic, pixels, enc in (
                ("/cam/color", color(k), "rgb8"),
                ("/cam/depth", np.round(depth(k) * 1000).astype(np.uint16), "16UC1"),
            ):
                data = pixels.tobytes()
                w.write_message(
                    topic,
                    RawImage(
                        timestamp=stamp,
                        frame_id=OPTICAL,
                        width=W,
                        height=H,
                        encoding=enc,
                        step=len(data) // H,
                        data=data,
                    ),
                    log_time=t,
                    publish_time=t,
                )
        w.finish()
    scan = open_mcap(str(path))
    assert len(scan) == 4 and scan.metadata["world_frame"] == "world"
    np.testing.assert_allclose(scan.infos[3].cam_to_world, pose(3), atol=1e-9)


@pytest.fixture
def colour_only_log(tmp_path):
    """Colour and camera info, but no depth stream."""
    path = tmp_path / "colour_only.mcap"
    with atomic_output(path) as f:
        w = Ros2LogWriter(f)
        w.write("/cam/color/image_raw", "sensor_msgs/msg/Image", ros_image(T0, OPTICAL, color(0), "rgb8"), T0)
        w.write(
            "/cam/color/camera_info", "sensor_msgs/msg/CameraInfo", ros_camera_info(T0, OPTICAL, K, W, H), T0
        )
        w.finish()
    return path


def test_no_depth_topic(colour_only_log):
    with pytest.raises(
        InputError, match=r"no depth image topic.*/cam/color/image_raw=color\); name one with depth_topic"
    ):
        open_mcap(str(colour_only_log))


def test_tf_that_covers_no_frame(tmp_path):
    def late_tf(w, k, t):  # TF only long after the images
        w.write(
            "/tf", "tf2_msgs/msg/TFMessage", ros_tf([ros_transform(t + 60 * S, "map", OPTICAL, pose(k))]), t
        )

    path = write_log(tmp_path / "late.mcap", tf=False, extra=late_tf)
    with pytest.raises(
        InputError, match=r"TF covers none of the 4 colour/depth pairs \(4 no TF at the colour stamp"
    ):
        open_mcap(str(path))


def test_scan_pickles_and_reads_from_threads(tmp_path):
    import pickle
    from concurrent.futures import ThreadPoolExecutor

    scan = open_mcap(str(write_log(tmp_path / "p.mcap", n=6, chunk_size=1)))
    copy = pickle.loads(pickle.dumps(scan))
    assert np.array_equal(copy[5].color, color(5))
    with ThreadPoolExecutor(3) as pool:
        frames = list(pool.map(lambda i: scan[i], [5, 0, 3, 1, 4, 2] * 3))
    assert all(np.array_equal(f.color, color(int(round((f.timestamp - T0) * 30 / S)))) for f in frames)


def test_cdr_header_fast_path_both_byte_orders():
    from loaders.robotlog.decode import cdr_header

    for order, kind in (("<", 1), (">", 0)):
        frame = b"/cam_optical\x00"
        data = bytes([0, kind, 0, 0]) + struct.pack(order + "iII", 12, 345, len(frame)) + frame + b"rest"
        assert cdr_header(data) == (12 * S + 345, "/cam_optical")
