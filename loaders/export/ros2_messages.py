"""ROS 2 messages as the dicts mcap_ros2 writes, their message definitions, and a writer that registers
schemas on first use."""

from __future__ import annotations

from typing import BinaryIO

import numpy as np

from loaders.tf_tree import split_transform

# --- ROS 2 message definitions (rosbag2 "ros2msg" concatenation) -------------------------------


_SEP = "=" * 80
_BLOCKS = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "Vector3  linear\nVector3  angular",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance",
    "sensor_msgs/PointField": (
        "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\nuint8 UINT16  = 4\nuint8 INT32   = 5\n"
        "uint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n"
        "string name\nuint32 offset\nuint8  datatype\nuint32 count"
    ),
    "sensor_msgs/RegionOfInterest": "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify",
}
_TOP = {
    "sensor_msgs/msg/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
        "uint32 step\nuint8[] data",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "sensor_msgs/msg/CompressedImage": (
        "std_msgs/Header header\nstring format\nuint8[] data",
        ["std_msgs/Header", "builtin_interfaces/Time"],
    ),
    "sensor_msgs/msg/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
        "float64[9]  k\nfloat64[9]  r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi",
        ["std_msgs/Header", "sensor_msgs/RegionOfInterest", "builtin_interfaces/Time"],
    ),
    "sensor_msgs/msg/PointCloud2": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n"
        "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense",
        ["std_msgs/Header", "sensor_msgs/PointField", "builtin_interfaces/Time"],
    ),
    "tf2_msgs/msg/TFMessage": (
        "geometry_msgs/TransformStamped[] transforms",
        [
            "geometry_msgs/TransformStamped",
            "std_msgs/Header",
            "geometry_msgs/Transform",
            "geometry_msgs/Vector3",
            "geometry_msgs/Quaternion",
            "builtin_interfaces/Time",
        ],
    ),
    "geometry_msgs/msg/PoseStamped": (
        "std_msgs/Header header\nPose pose",
        [
            "std_msgs/Header",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "builtin_interfaces/Time",
        ],
    ),
    "nav_msgs/msg/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist",
        [
            "std_msgs/Header",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
            "builtin_interfaces/Time",
        ],
    ),
}


def msgdef(datatype: str) -> str:
    """Full definition text of a message type, dependencies appended as rosbag2 does."""
    fields, deps = _TOP[datatype]
    parts = [fields] + [f"{_SEP}\nMSG: {dep}\n{_BLOCKS[dep]}" for dep in deps]
    return "\n".join(parts) + "\n"


# --- message builders (plain dicts, as mcap_ros2's writer accepts) ------------------------------


def ros_header(stamp_ns: int, frame_id: str) -> dict:
    return {
        "stamp": {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)},
        "frame_id": frame_id,
    }


def ros_image(stamp_ns: int, frame_id: str, pixels: np.ndarray, encoding: str) -> dict:
    """sensor_msgs/Image from an (H, W[, C]) array already in `encoding`'s layout (little-endian)."""
    pixels = np.ascontiguousarray(pixels)
    h, w = pixels.shape[:2]
    data = pixels.astype(pixels.dtype.newbyteorder("<"), copy=False).tobytes()
    return {
        "header": ros_header(stamp_ns, frame_id),
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": len(data) // h,
        "data": data,
    }


def ros_pointcloud2(stamp_ns: int, frame_id: str, fields: dict[str, np.ndarray]) -> dict:
    """sensor_msgs/PointCloud2 of float32 fields (each (H, W); H > 1 for an organised cloud), little-endian;
    NaN x marks a missing return (is_dense false)."""
    names = list(fields)
    first = np.asarray(fields[names[0]])
    h, w = (1, first.size) if first.ndim == 1 else first.shape
    points = np.empty((h, w), dtype=[(n, "<f4") for n in names])
    for n in names:
        points[n] = np.asarray(fields[n], np.float32).reshape(h, w)
    return {
        "header": ros_header(stamp_ns, frame_id),
        "height": h,
        "width": w,
        "fields": [{"name": n, "offset": 4 * k, "datatype": 7, "count": 1} for k, n in enumerate(names)],
        "is_bigendian": False,
        "point_step": 4 * len(names),
        "row_step": 4 * len(names) * w,
        "data": points.tobytes(),
        "is_dense": bool(np.isfinite(points["x"]).all()) if "x" in names else True,
    }


def ros_compressed(stamp_ns: int, frame_id: str, data: bytes, fmt: str) -> dict:
    return {"header": ros_header(stamp_ns, frame_id), "format": fmt, "data": data}


def ros_camera_info(
    stamp_ns: int,
    frame_id: str,
    K: np.ndarray,
    width: int,
    height: int,
    D=(),
    model: str = "plumb_bob",
    P: np.ndarray | None = None,
) -> dict:
    K = np.asarray(K, dtype=np.float64)
    P = np.hstack([K, np.zeros((3, 1))]) if P is None else np.asarray(P, dtype=np.float64)
    D = list(map(float, D)) or [0.0] * (
        8 if model == "rational_polynomial" else 4 if model == "equidistant" else 5
    )
    return {
        "header": ros_header(stamp_ns, frame_id),
        "height": height,
        "width": width,
        "distortion_model": model,
        "d": D,
        "k": K.ravel().tolist(),
        "r": np.eye(3).ravel().tolist(),
        "p": P.ravel().tolist(),
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def ros_transform(stamp_ns: int, parent: str, child: str, T: np.ndarray) -> dict:
    t, q = split_transform(T)
    return {
        "header": ros_header(stamp_ns, parent),
        "child_frame_id": child,
        "transform": {
            "translation": dict(zip("xyz", map(float, t), strict=True)),
            "rotation": dict(zip("xyzw", map(float, q), strict=True)),
        },
    }


def ros_tf(transforms: list[dict]) -> dict:
    return {"transforms": transforms}


def ros_pose_stamped(stamp_ns: int, frame_id: str, T: np.ndarray) -> dict:
    t, q = split_transform(T)
    return {
        "header": ros_header(stamp_ns, frame_id),
        "pose": {
            "position": dict(zip("xyz", map(float, t), strict=True)),
            "orientation": dict(zip("xyzw", map(float, q), strict=True)),
        },
    }


# --- writer ------------------------------------------------------------------------------------


class Ros2LogWriter:
    """mcap_ros2's writer with schemas registered on first use: `write(topic, type, msg, log_time)`."""

    def __init__(self, stream: BinaryIO, chunk_size: int = 1 << 20, compression: str = "zstd") -> None:
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer

        self._writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType[compression.upper()])
        self._schemas: dict[str, object] = {}

    def write(self, topic: str, datatype: str, message: dict, log_time: int) -> None:
        if datatype not in self._schemas:
            self._schemas[datatype] = self._writer.register_msgdef(datatype, msgdef(datatype))
        self._writer.write_message(
            topic, self._schemas[datatype], message, log_time=int(log_time), publish_time=int(log_time)
        )

    def finish(self) -> None:
        self._writer.finish()
