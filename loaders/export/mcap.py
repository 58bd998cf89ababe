"""Write a `Scan` as a robot log: ROS 2 (CDR) or Foxglove (protobuf) MCAP.

The ROS 2 profile mimics a RealSense driver: colour on /camera/color/image_raw (or …/compressed), depth
aligned to colour on /camera/aligned_depth_to_color/image_raw (or …/compressedDepth, PNG or RVL), a
CameraInfo per image, and a TF tree map → odom → base_link → camera_link → camera_color_optical_frame
whose dynamic part (map→odom drift, odom→base_link) composes with static mounting edges to the camera
pose. With `lidar=True` a simulated spinning LiDAR (rigidly mounted on base_link, ray-cast against the
scan's mesh) publishes sensor_msgs/PointCloud2 on /lidar/points; `camera_tf=False` leaves out the dynamic
TF, so the log has to be posed from LiDAR odometry. Every message gets an explicit log_time (header stamp + a fixed latency), so files are
deterministic; the file is written under a temporary name and renamed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import BinaryIO

import numpy as np

from loaders.export.codecs import depth_to_mm, encode_compressed_depth, encode_jpeg, encode_png
from loaders.export.lidar_sim import LidarSimulator, LidarSpec
from loaders.export.rig import (
    BASE,
    BASE_TO_LIDAR,
    LIDAR,
    LIDAR_TOPIC,
    OPTICAL,
    STATIC_EDGES,
    camera_tf_edges,
    lidar_to_world,
)
from loaders.export.ros2_messages import (
    Ros2LogWriter,
    ros_camera_info,
    ros_compressed,
    ros_image,
    ros_pointcloud2,
    ros_tf,
    ros_transform,
)
from loaders.tf_tree import split_transform
from search3d_rec.atomic import atomic_output
from search3d_rec.errors import InputError
from search3d_rec.scan import Scan

# --- ROS 2 message definitions (rosbag2 "ros2msg" concatenation) -------------------------------


# --- writers -----------------------------------------------------------------------------------


def frame_stamps(scan: Scan, start_ns: int, fps: float) -> dict[int, int]:
    """Header stamp per frame index: the scan's own timestamps (shifted to start_ns) when they
    increase strictly, else a steady fps."""
    ts = np.array([info.timestamp for info in scan.infos], dtype=np.int64)
    if len(ts) > 1 and np.all(np.diff(ts) > 0):
        stamps = [int(start_ns + t - ts[0]) for t in ts]
    else:
        stamps = [int(start_ns + round(i * 1e9 / fps)) for i in range(len(ts))]
    return {info.index: s for info, s in zip(scan.infos, stamps, strict=True)}


def export_mcap(
    scan: Scan,
    path: str | os.PathLike,
    profile: str = "ros2",
    compressed: bool = False,
    compressed_depth: str | None = None,
    *,
    depth_encoding: str = "16UC1",
    jpeg_quality: int = 90,
    depth_max: float = 10.0,
    depth_quantization: float = 100.0,
    drift: bool = True,
    depth_delay_ns: int = 0,
    start_ns: int = 1_700_000_000 * 1_000_000_000,
    fps: float = 30.0,
    latency_ns: int = 3_000_000,
    lidar: bool | LidarSpec = False,
    camera_tf: bool = True,
) -> Path:
    """Write `scan` as an MCAP log and return the path.

    profile "ros2" (CDR, RealSense-style topics) or "foxglove" (protobuf foxglove.* schemas);
    compressed: JPEG colour; compressed_depth: None (raw `depth_encoding`, 16UC1 mm or 32FC1 m), "png"
    or "rvl" (ROS 2 only); depth_delay_ns stamps depth later than colour; frames without a pose get no
    /tf sample. lidar (True or a `LidarSpec`; ROS 2 only, needs `scan.mesh`): a simulated LiDAR sweep
    on /lidar/points at the frame stamps and a static base_link → lidar_link edge; camera_tf=False writes
    no dynamic TF (only the static mounts).
    """
    if profile not in ("ros2", "foxglove"):
        raise InputError(f"profile must be 'ros2' or 'foxglove', not {profile!r}")
    if depth_encoding not in ("16UC1", "32FC1"):
        raise InputError(f"depth_encoding must be '16UC1' or '32FC1', not {depth_encoding!r}")
    if compressed_depth not in (None, "png", "rvl"):
        raise InputError(f"compressed_depth must be None, 'png' or 'rvl', not {compressed_depth!r}")
    if profile == "foxglove" and compressed_depth == "rvl":
        raise InputError(
            "RVL depth exists only in the ROS 2 profile; use compressed_depth='png' for Foxglove"
        )
    if lidar and profile != "ros2":
        raise InputError("the simulated LiDAR exists only in the ROS 2 profile; use profile='ros2'")
    if lidar and scan.mesh is None:
        raise InputError(
            f"{scan.source}: lidar=True ray-casts against the scan's mesh, and this scan has none; "
            "use a scan with a mesh (e.g. synthetic) or lidar=False"
        )
    spec = (lidar if isinstance(lidar, LidarSpec) else LidarSpec()) if lidar else None
    stamps = frame_stamps(scan, start_ns, fps)
    options = RosOptions(
        compressed,
        compressed_depth,
        depth_encoding,
        jpeg_quality,
        depth_max,
        depth_quantization,
        drift,
        depth_delay_ns,
        latency_ns,
        camera_tf,
        spec,
    )
    write = _write_ros2 if profile == "ros2" else _write_foxglove
    with atomic_output(path) as f:
        write(scan, stamps, f, options)
    return Path(path)


@dataclass(frozen=True)
class RosOptions:
    compressed: bool
    compressed_depth: str | None
    depth_encoding: str
    jpeg_quality: int
    depth_max: float
    z0: float
    drift: bool
    depth_delay_ns: int
    latency_ns: int
    camera_tf: bool = True
    lidar: LidarSpec | None = None


def _depth_payload(depth: np.ndarray, o: RosOptions) -> tuple[str, object, str]:
    """('compressed', data, format) or ('raw', pixels, encoding) for one depth image."""
    if o.compressed_depth:
        data, fmt = encode_compressed_depth(depth, o.depth_encoding, o.compressed_depth, o.depth_max, o.z0)
        return "compressed", data, fmt
    if o.depth_encoding == "16UC1":
        return "raw", depth_to_mm(depth), "16UC1"
    return "raw", np.where(depth > 0, depth, np.nan).astype(np.float32), "32FC1"


def _write_ros2(scan: Scan, stamps: dict[int, int], f: BinaryIO, o: RosOptions) -> None:
    log = Ros2LogWriter(f)
    write_ros2_messages(scan, stamps, log, o)
    log.finish()


def write_ros2_messages(scan: Scan, stamps: dict[int, int], log, o: RosOptions) -> None:
    """The ROS 2 profile's messages (as plain dicts) through `log.write(topic, type, message, log_time)`:
    what every ROS container writer (MCAP, rosbag2, ROS 1 bag) records for a scan."""
    color_topic = "/camera/color/image_raw" + ("/compressed" if o.compressed else "")
    depth_base = "/camera/aligned_depth_to_color"
    depth_topic = depth_base + "/image_raw" + ("/compressedDepth" if o.compressed_depth else "")
    t0 = min(stamps.values(), default=0)
    static = STATIC_EDGES + ([(BASE, LIDAR, BASE_TO_LIDAR)] if o.lidar else [])
    log.write(
        "/tf_static", "tf2_msgs/msg/TFMessage", ros_tf([ros_transform(t0, p, c, T) for p, c, T in static]), t0
    )
    simulator = LidarSimulator(scan.mesh, o.lidar) if o.lidar else None
    for position, frame in enumerate(scan.iter_frames()):
        stamp = stamps[frame.index]
        log_time = stamp + o.latency_ns
        if simulator is not None and frame.cam_to_world is not None and position % o.lidar.every == 0:
            sweep = simulator.sweep(lidar_to_world(frame.cam_to_world), seed=frame.index)
            log.write(
                LIDAR_TOPIC, "sensor_msgs/msg/PointCloud2", ros_pointcloud2(stamp, LIDAR, sweep), log_time
            )
        if frame.cam_to_world is not None and o.camera_tf:
            edges = camera_tf_edges(frame.cam_to_world, (stamp - t0) / 1e9, o.drift)
            log.write(
                "/tf",
                "tf2_msgs/msg/TFMessage",
                ros_tf([ros_transform(stamp, p, c, T) for p, c, T in edges]),
                log_time,
            )
        h, w = frame.depth.shape
        info = ros_camera_info(stamp, OPTICAL, frame.K, w, h)
        log.write("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", info, log_time)
        if o.compressed:
            msg = ros_compressed(
                stamp, OPTICAL, encode_jpeg(frame.color, o.jpeg_quality), "rgb8; jpeg compressed bgr8"
            )
            log.write(color_topic, "sensor_msgs/msg/CompressedImage", msg, log_time)
        else:
            log.write(
                color_topic, "sensor_msgs/msg/Image", ros_image(stamp, OPTICAL, frame.color, "rgb8"), log_time
            )
        d_stamp = stamp + o.depth_delay_ns
        kind, payload, enc = _depth_payload(frame.depth, o)
        if kind == "compressed":
            log.write(
                depth_topic,
                "sensor_msgs/msg/CompressedImage",
                ros_compressed(d_stamp, OPTICAL, payload, enc),
                d_stamp + o.latency_ns,
            )
        else:
            log.write(
                depth_topic,
                "sensor_msgs/msg/Image",
                ros_image(d_stamp, OPTICAL, payload, enc),
                d_stamp + o.latency_ns,
            )
        log.write(
            depth_base + "/camera_info",
            "sensor_msgs/msg/CameraInfo",
            ros_camera_info(d_stamp, OPTICAL, frame.K, w, h),
            d_stamp + o.latency_ns,
        )


def _write_foxglove(scan: Scan, stamps: dict[int, int], f: BinaryIO, o: RosOptions) -> None:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    def stamp_of(ns: int) -> Timestamp:
        ts = Timestamp()
        ts.FromNanoseconds(int(ns))
        return ts

    def transforms(stamp: int, edges) -> FrameTransforms:
        out = FrameTransforms()
        for parent, child, T in edges:
            t, q = split_transform(T)
            tr = FrameTransform(timestamp=stamp_of(stamp), parent_frame_id=parent, child_frame_id=child)
            tr.translation.x, tr.translation.y, tr.translation.z = map(float, t)
            tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w = map(float, q)
            out.transforms.append(tr)
        return out

    def raw(stamp: int, pixels: np.ndarray, encoding: str) -> RawImage:
        data = np.ascontiguousarray(pixels).tobytes()
        h, w = pixels.shape[:2]
        return RawImage(
            timestamp=stamp_of(stamp),
            frame_id=OPTICAL,
            width=w,
            height=h,
            encoding=encoding,
            step=len(data) // h,
            data=data,
        )

    writer = Writer(f)
    t0 = min(stamps.values(), default=0)
    writer.write_message("/tf_static", transforms(t0, STATIC_EDGES), log_time=t0, publish_time=t0)
    for frame in scan.iter_frames():
        stamp = stamps[frame.index]
        log_time = stamp + o.latency_ns
        if frame.cam_to_world is not None and o.camera_tf:
            edges = camera_tf_edges(frame.cam_to_world, (stamp - t0) / 1e9, o.drift)
            writer.write_message("/tf", transforms(stamp, edges), log_time=log_time, publish_time=log_time)
        h, w = frame.depth.shape
        K = np.asarray(frame.K, dtype=np.float64)
        calib = CameraCalibration(
            timestamp=stamp_of(stamp),
            frame_id=OPTICAL,
            width=w,
            height=h,
            distortion_model="plumb_bob",
            D=[0.0] * 5,
            K=K.ravel().tolist(),
            R=np.eye(3).ravel().tolist(),
            P=np.hstack([K, np.zeros((3, 1))]).ravel().tolist(),
        )
        writer.write_message("/camera/color/calibration", calib, log_time=log_time, publish_time=log_time)
        if o.compressed:
            msg = CompressedImage(
                timestamp=stamp_of(stamp),
                frame_id=OPTICAL,
                format="jpeg",
                data=encode_jpeg(frame.color, o.jpeg_quality),
            )
            writer.write_message("/camera/color/compressed", msg, log_time=log_time, publish_time=log_time)
        else:
            writer.write_message(
                "/camera/color/image",
                raw(stamp, frame.color, "rgb8"),
                log_time=log_time,
                publish_time=log_time,
            )
        d_stamp = stamp + o.depth_delay_ns
        if o.compressed_depth == "png":
            mm = depth_to_mm(frame.depth, o.depth_max)
            msg = CompressedImage(
                timestamp=stamp_of(d_stamp), frame_id=OPTICAL, format="png", data=encode_png(mm)
            )
            writer.write_message(
                "/camera/depth/compressed",
                msg,
                log_time=d_stamp + o.latency_ns,
                publish_time=d_stamp + o.latency_ns,
            )
        else:
            _, pixels, enc = _depth_payload(frame.depth, replace(o, compressed_depth=None))
            writer.write_message(
                "/camera/depth/image",
                raw(d_stamp, pixels, enc),
                log_time=d_stamp + o.latency_ns,
                publish_time=d_stamp + o.latency_ns,
            )
    writer.finish()
