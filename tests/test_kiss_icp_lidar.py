"""LiDAR poses for MCAP logs: PointCloud2 decoding, simulated LiDAR export, KISS-ICP LiDAR odometry."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from loaders.export.lidar_sim import LidarSpec
from loaders.export.mcap import export_mcap
from loaders.export.rig import BASE_TO_CAMERA_LINK, BASE_TO_LIDAR, CAMERA_LINK_TO_OPTICAL
from loaders.export.ros2_messages import Ros2LogWriter, ros_camera_info, ros_image, ros_pointcloud2
from loaders.kiss_icp import LIDAR_POSE_SOURCE, absolute_trajectory_error, estimate_poses
from loaders.mcap.describe import describe_mcap
from loaders.mcap.lidar import lidar_poses_for_scan
from loaders.mcap.reader import open_mcap
from loaders.robotlog.lidar import scan_lidar
from loaders.robotlog.pointcloud import pointcloud2_points, pointcloud2_xyz
from search3d_rec.errors import InputError

START_NS = 1_700_000_000 * 1_000_000_000  # export_mcap's default first stamp


# --- PointCloud2 decoding ----------------------------------------------------------------------


def _field(name: str, offset: int, datatype: int) -> SimpleNamespace:
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=1)


def _cloud(points: np.ndarray, fields, height: int, row_pad: int = 0, bigendian: bool = False):
    """A PointCloud2-like message from a structured array (height rows), each row padded by row_pad bytes."""
    rows = points.reshape(height, -1)
    width, step = rows.shape[1], points.dtype.itemsize
    data = b"".join(row.tobytes() + b"\xee" * row_pad for row in rows)
    return SimpleNamespace(
        height=height,
        width=width,
        fields=fields,
        is_bigendian=bigendian,
        point_step=step,
        row_step=width * step + row_pad,
        data=data,
        is_dense=False,
    )


def test_pointcloud2_offsets_padding_and_nan():
    # Velodyne-like layout: x y z, 4 pad bytes, intensity, ring (uint16), pad, time; rows padded too
    dtype = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )
    pts = np.zeros(6, dtype)
    pts["x"] = [1, 2, np.nan, 4, 5, 6]
    pts["y"], pts["z"] = np.arange(6) + 10, np.arange(6) + 20
    pts["time"] = np.linspace(0, 0.1, 6)
    fields = [_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 7), _field("intensity", 16, 7),
              _field("ring", 20, 4), _field("time", 24, 7)]
    xyz, times = pointcloud2_points(_cloud(pts, fields, height=2, row_pad=8))
    keep = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(xyz, np.stack([pts["x"], pts["y"], pts["z"]], 1)[keep])
    np.testing.assert_allclose(times, pts["time"][keep].astype(np.float64))
    assert xyz.dtype == np.float64 and pointcloud2_xyz(_cloud(pts, fields, 2, 8)).dtype == np.float32


def test_pointcloud2_big_endian_float64_at_odd_offsets():
    dtype = np.dtype({"names": ["z", "x", "y"], "formats": [">f8", ">f8", ">f8"], "offsets": [1, 9, 17],
                      "itemsize": 27})
    pts = np.zeros(3, dtype)
    pts["x"], pts["y"], pts["z"] = [0.5, -1.25, 3.0], [7.0, 8.0, 9.0], [1e-3, 2.0, -4.0]
    fields = [_field("z", 1, 8), _field("x", 9, 8), _field("y", 17, 8)]
    xyz, times = pointcloud2_points(_cloud(pts, fields, height=1, bigendian=True))
    np.testing.assert_array_equal(xyz, np.stack([pts["x"], pts["y"], pts["z"]], 1))
    assert times is None


@pytest.mark.parametrize(
    "change,message",
    [
        ({"fields": [_field("x", 0, 7), _field("y", 4, 7)]}, "no z field"),
        ({"data": b"\0" * 20}, "data has 20 bytes"),
        ({"fields": [_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 9)]}, "unknown datatype 9"),
        ({"fields": [_field("x", 0, 7), _field("y", 4, 7), _field("z", 10, 7)]}, "overruns point_step"),
        ({"row_step": 8}, "exceeds row_step"),
    ],
)
def test_pointcloud2_bad_layouts(change, message):
    pts = np.zeros(2, [("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    msg = _cloud(pts, [_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 7)], height=1)
    for key, value in change.items():
        setattr(msg, key, value)
    with pytest.raises(ValueError, match=message):
        pointcloud2_points(msg)


def test_pointcloud2_round_trip_through_the_ros2_codec(tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    rng = np.random.default_rng(0)
    grid = {k: rng.normal(size=(4, 5)).astype(np.float32) for k in ("x", "y", "z", "intensity")}
    grid["x"][1, 2] = np.nan
    path = tmp_path / "cloud.mcap"
    with open(path, "wb") as f:
        log = Ros2LogWriter(f)
        log.write("/points", "sensor_msgs/msg/PointCloud2", ros_pointcloud2(5, "lidar", grid), 5)
        log.finish()
    (message,) = list(read_ros2_messages(str(path)))
    assert message.ros_msg.height == 4 and not message.ros_msg.is_dense
    xyz, _ = pointcloud2_points(message.ros_msg)
    expected = np.stack([grid[k].ravel() for k in "xyz"], 1)
    np.testing.assert_array_equal(xyz, expected[np.isfinite(expected).all(1)])


# --- MCAP logs posed from the LiDAR ------------------------------------------------------------


@pytest.fixture(scope="module")
def room():
    from loaders import open_scan

    scan = open_scan("synthetic:living_room?seed=7&frames=240&width=160&height=120")
    return scan.with_infos(scan.infos[:42])


def _truth(room, scan) -> list[np.ndarray]:
    by_stamp = {info.timestamp: info.cam_to_world for info in room.infos}
    return [by_stamp[info.timestamp - START_NS] for info in scan.infos]


def test_lidar_only_log_is_posed_by_lidar_odometry(room, tmp_path, caplog):
    # a sweep every 2nd frame with 1 cm range noise: odd frames are interpolated, the last frame (after
    # the last sweep) is not extrapolated
    path = export_mcap(room, tmp_path / "lidar.mcap", lidar=LidarSpec(every=2, noise=0.01), camera_tf=False)
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_mcap(str(path))
    said = [r.message for r in caplog.records if "LiDAR odometry on /lidar/points" in r.message]
    assert len(said) == 1 and "no TF reaches 'camera_color_optical_frame'" in said[0]
    assert scan.pose_source.startswith(LIDAR_POSE_SOURCE) and scan.has_poses
    assert len(scan) == 41 and scan.metadata["skipped"] == {"outside the LiDAR odometry's time range": 1}
    assert [i.index for i in scan.infos] == list(range(41))
    ate = absolute_trajectory_error([i.cam_to_world for i in scan.infos], _truth(room, scan))
    print(f"LiDAR odometry ATE {ate * 100:.2f} cm over {len(scan)} frames")
    assert ate < 0.03
    # world = the first sweep's LiDAR frame: the first camera pose is the LiDAR → camera mount
    mount = np.linalg.inv(BASE_TO_LIDAR) @ BASE_TO_CAMERA_LINK @ CAMERA_LINK_TO_OPTICAL
    np.testing.assert_allclose(scan.infos[0].cam_to_world, mount, atol=1e-6)
    assert scan[3].depth.shape == (120, 160)  # pixels still read through the plan after re-indexing
    assert estimate_poses(scan) is scan  # already posed from the LiDAR
    chosen = describe_mcap(str(path))["chosen"]
    assert chosen["lidar_topic"] == "/lidar/points" and chosen["pose_source"].startswith(LIDAR_POSE_SOURCE)


def test_estimate_poses_prefers_the_lidar_of_a_tf_posed_log(room, tmp_path):
    scan = open_mcap(str(export_mcap(room.with_infos(room.infos[:30]), tmp_path / "both.mcap", lidar=True)))
    assert scan.pose_source.startswith("tf") and scan.metadata["lidar_topics"] == ["/lidar/points"]
    posed = estimate_poses(scan, lidar=scan_lidar(scan))
    assert posed.pose_source == f"{LIDAR_POSE_SOURCE} (/lidar/points)" and len(posed) == 30
    tf_poses = [i.cam_to_world for i in scan.infos]
    np.testing.assert_allclose(posed.infos[0].cam_to_world, tf_poses[0], atol=1e-9)  # anchored like depth odometry
    assert absolute_trajectory_error([i.cam_to_world for i in posed.infos], tf_poses) < 0.03
    # an explicit lidar_topic overrides TF in the loader as well
    forced = open_mcap(str(tmp_path / "both.mcap"), lidar_topic="/lidar/points")
    assert forced.pose_source == posed.pose_source
    # the same odometry both ways, up to the anchoring (bit for bit when KISS-ICP runs on one thread)
    anchor = posed.infos[0].cam_to_world @ np.linalg.inv(forced.infos[0].cam_to_world)
    for a, b in zip(forced.infos, posed.infos, strict=True):
        np.testing.assert_allclose(anchor @ a.cam_to_world, b.cam_to_world, atol=1e-9)


def _tiny_log(path, cloud_frame: str | None) -> str:
    """Three RGB-D frames, CameraInfo, no TF; optionally a PointCloud2 topic in `cloud_frame`."""
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]])
    with open(path, "wb") as f:
        log = Ros2LogWriter(f)
        for k in range(3):
            t = START_NS + k * 33_000_000
            color = np.full((24, 32, 3), 40 * k, np.uint8)
            depth = np.full((24, 32), 1500, np.uint16)
            log.write("/camera/color/image_raw", "sensor_msgs/msg/Image", ros_image(t, "cam", color, "rgb8"), t)
            log.write("/camera/depth/image_raw", "sensor_msgs/msg/Image", ros_image(t, "cam", depth, "16UC1"), t)
            log.write("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", ros_camera_info(t, "cam", K, 32, 24), t)
            if cloud_frame:
                grid = {c: np.ones((2, 8), np.float32) for c in "xyz"}
                log.write("/velodyne_points", "sensor_msgs/msg/PointCloud2", ros_pointcloud2(t, cloud_frame, grid), t)
        log.finish()
    return str(path)


def test_neither_tf_nor_lidar_is_a_one_line_error(tmp_path, caplog):
    path = _tiny_log(tmp_path / "bare.mcap", cloud_frame=None)
    with caplog.at_level(logging.WARNING, logger="search3d_rec"):
        scan = open_mcap(path)  # unposed frames stay usable (depth odometry can pose them)
    assert not scan.has_poses
    assert any("--poses kiss-icp" in r.message and "pose_topic" in r.message for r in caplog.records)
    with pytest.raises(InputError, match=r"no sensor_msgs/PointCloud2 LiDAR topic.*`--poses kiss-icp`.*pose_topic") as err:
        lidar_poses_for_scan(path, scan)
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match=r"--poses kiss-icp.*pose_topic"):
        open_mcap(path, lidar_topic="/lidar/points")


def test_lidar_not_in_tf_is_not_used(tmp_path):
    path = _tiny_log(tmp_path / "velodyne.mcap", cloud_frame="velodyne")
    scan = open_mcap(path)  # no extrinsic: the LiDAR cannot pose the camera, frames stay unposed
    assert not scan.has_poses and scan.metadata["lidar_topics"] == ["/velodyne_points"]
    with pytest.raises(InputError, match=r"LiDAR frame 'velodyne' .* not connected to the camera frame 'cam'.*tf_static"):
        open_mcap(path, lidar_topic="/velodyne_points")


def test_lidar_export_needs_a_mesh_and_ros2(room, tmp_path):
    with pytest.raises(InputError, match="ROS 2 profile"):
        export_mcap(room, tmp_path / "x.mcap", profile="foxglove", lidar=True)
    with pytest.raises(InputError, match="has none"):
        export_mcap(room.with_mesh(None), tmp_path / "x.mcap", lidar=True)
