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
import struct
from dataclasses import dataclass, replace
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from loaders.mcap_decode import COMPRESSED_DEPTH_HEADER
from loaders.tf_tree import split_transform
from search3d_rec.atomic import atomic_output
from search3d_rec.errors import InputError
from search3d_rec.scan import Scan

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


# --- codecs ------------------------------------------------------------------------------------


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(image: np.ndarray, level: int = 1) -> bytes:
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """uint16 millimetres, 0 where invalid or out of range."""
    mm = np.rint(np.asarray(depth_m, dtype=np.float32) * np.float32(1000.0))
    with np.errstate(invalid="ignore"):
        valid = (mm >= 0) & (mm <= 65535)  # False for NaN
    return np.where(valid, mm, 0).astype(np.uint16)


def inverse_depth_quantise(depth_m: np.ndarray, depth_max: float = 10.0, z0: float = 100.0):
    """(q uint16, A, B) with q = A/depth + B below depth_max, 0 elsewhere (compressedDepth 32FC1)."""
    a = np.float32(z0 * (z0 + 1.0))
    b = np.float32(1.0 - a / depth_max)
    depth = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0) & (depth < depth_max)
    q = np.zeros(depth.shape, np.uint16)
    q[valid] = np.clip(a / depth[valid] + b, 0, 65535).astype(np.uint16)
    return q, float(a), float(b)


def rvl_encode(values: np.ndarray) -> bytes:
    """RVL-encode uint16 values (row-major), the inverse of `mcap_decode.rvl_decode`."""
    v = np.asarray(values, dtype=np.uint16).ravel()
    if v.size == 0:
        return b""
    nonzero = v != 0
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(nonzero.astype(np.int8))) + 1, [v.size]])
    lengths = list(np.diff(bounds))
    if nonzero[0]:
        lengths.insert(0, 0)  # runs alternate zeros, non-zeros, starting with zeros
    if len(lengths) % 2:
        lengths.append(0)
    zeros, counts = np.array(lengths[0::2], np.int64), np.array(lengths[1::2], np.int64)
    signed = v[nonzero].astype(np.int16).astype(np.int64)  # the reference codec works on int16
    delta = signed - np.concatenate([[0], signed[:-1]])
    zigzag = (delta << 1) ^ (delta >> 63)
    header_at = 2 * np.arange(len(zeros)) + np.concatenate([[0], np.cumsum(counts)[:-1]])
    seq = np.empty(2 * len(zeros) + len(zigzag), np.int64)
    is_delta = np.ones(len(seq), bool)
    is_delta[header_at] = is_delta[header_at + 1] = False
    seq[header_at], seq[header_at + 1], seq[is_delta] = zeros, counts, zigzag
    n_nibbles = np.ones(len(seq), np.int64)
    for shift in range(3, 33, 3):
        n_nibbles += (seq >> shift) > 0
    rep = np.repeat(seq, n_nibbles)
    k = np.arange(len(rep)) - np.repeat(np.cumsum(n_nibbles) - n_nibbles, n_nibbles)
    nibbles = ((rep >> (3 * k)) & 7) | np.where(k < np.repeat(n_nibbles, n_nibbles) - 1, 8, 0)
    nibbles = np.concatenate([nibbles, np.zeros(-len(nibbles) % 8, np.int64)]).reshape(-1, 8)
    words = (nibbles << np.arange(28, -1, -4)).sum(axis=1).astype("<u4")
    return words.tobytes()


def encode_compressed_depth(
    depth_m: np.ndarray,
    encoding: str = "16UC1",
    codec: str = "png",
    depth_max: float = 10.0,
    z0: float = 100.0,
) -> tuple[bytes, str]:
    """(data, format) of a compressedDepth message, as compressed_depth_image_transport writes it."""
    if encoding == "16UC1":
        q = depth_to_mm(depth_m)
        q[q > depth_max * 1000] = 0
        a = b = 0.0
    elif encoding == "32FC1":
        q, a, b = inverse_depth_quantise(depth_m, depth_max, z0)
    else:
        raise InputError(f"compressedDepth supports 16UC1 and 32FC1, not {encoding!r}")
    if codec == "png":
        payload = encode_png(q)
    elif codec == "rvl":
        payload = struct.pack("<II", q.shape[1], q.shape[0]) + rvl_encode(q)
    else:
        raise InputError(f"compressed_depth must be None, 'png' or 'rvl', not {codec!r}")
    return COMPRESSED_DEPTH_HEADER.pack(0, a, b) + payload, f"{encoding}; compressedDepth {codec}"


# --- the TF tree a robot would publish ---------------------------------------------------------

WORLD, ODOM, BASE, CAMERA_LINK, OPTICAL = (
    "map",
    "odom",
    "base_link",
    "camera_link",
    "camera_color_optical_frame",
)


def _rigid(rotvec, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation
    return T


# camera mounted 1.1 m up, 5 cm forward, pitched down 10°; optical axes from the link's x-forward axes
BASE_TO_CAMERA_LINK = _rigid([0.0, np.deg2rad(10.0), 0.0], [0.05, 0.02, 1.1])
CAMERA_LINK_TO_OPTICAL = np.eye(4)
CAMERA_LINK_TO_OPTICAL[:3, :3] = Rotation.from_euler("xyz", [-np.pi / 2, 0.0, -np.pi / 2]).as_matrix()
OPTICAL_TO_BASE = np.linalg.inv(BASE_TO_CAMERA_LINK @ CAMERA_LINK_TO_OPTICAL)


def map_to_odom(t_s: float, drift: bool) -> np.ndarray:
    """A slow localisation drift: 1 cm/s and 0.1°/s."""
    if not drift:
        return np.eye(4)
    return _rigid([0.0, 0.0, np.deg2rad(0.1) * t_s], [0.01 * t_s, -0.005 * t_s, 0.0])


def camera_tf_edges(
    cam_to_world: np.ndarray, t_s: float, drift: bool = True
) -> list[tuple[str, str, np.ndarray]]:
    """Dynamic (parent, child, T) edges whose composition with the static mount is `cam_to_world`."""
    T_map_odom = map_to_odom(t_s, drift)
    T_odom_base = np.linalg.inv(T_map_odom) @ cam_to_world @ OPTICAL_TO_BASE
    return [(WORLD, ODOM, T_map_odom), (ODOM, BASE, T_odom_base)]


STATIC_EDGES = [(BASE, CAMERA_LINK, BASE_TO_CAMERA_LINK), (CAMERA_LINK, OPTICAL, CAMERA_LINK_TO_OPTICAL)]

# --- a simulated spinning LiDAR ----------------------------------------------------------------

LIDAR, LIDAR_TOPIC = "lidar_link", "/lidar/points"
# LiDAR on a mast 1.3 m up, 5 cm behind the camera, turned 90° (its x axis to the robot's left)
BASE_TO_LIDAR = _rigid([0.0, 0.0, np.pi / 2], [-0.05, 0.0, 1.3])


@dataclass(frozen=True)
class LidarSpec:
    """A spinning multi-beam LiDAR: `beams` rings over `fov_deg` (elevation), `columns` azimuth steps."""

    beams: int = 16
    columns: int = 1024
    fov_deg: tuple[float, float] = (-15.0, 15.0)
    max_range: float = 30.0
    noise: float = 0.0  # range noise σ (m)
    every: int = 1  # one sweep every `every` frames


def lidar_directions(spec: LidarSpec) -> np.ndarray:
    """(beams, columns, 3) unit ray directions in the LiDAR frame (x forward, z up, counter-clockwise)."""
    elevation = np.deg2rad(np.linspace(spec.fov_deg[0], spec.fov_deg[1], spec.beams))[:, None]
    azimuth = 2 * np.pi * np.arange(spec.columns) / spec.columns
    return np.stack(
        np.broadcast_arrays(
            np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)
        ),
        axis=-1,
    )


class LidarSimulator:
    """Ray-casts one LiDAR sweep (instantaneous, no motion distortion) against a mesh."""

    def __init__(self, mesh, spec: LidarSpec) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)),
        )
        self.spec = spec
        self.directions = lidar_directions(spec)

    def sweep(self, lidar_to_world: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
        """x, y, z (LiDAR frame, NaN where nothing is hit in range) and intensity (|cos incidence|), (beams, columns)."""
        R, origin = lidar_to_world[:3, :3], lidar_to_world[:3, 3]
        d = self.directions.reshape(-1, 3)
        rays = np.hstack([np.broadcast_to(origin, d.shape), d @ R.T]).astype(np.float32)
        hits = self.scene.cast_rays(self._o3d.core.Tensor(rays))
        r = hits["t_hit"].numpy().astype(np.float64)
        if self.spec.noise > 0:
            r = r + np.random.default_rng([int(seed), 11]).normal(0.0, self.spec.noise, r.shape)
        r[~(np.isfinite(r) & (r <= self.spec.max_range))] = np.nan
        normals = hits["primitive_normals"].numpy()
        intensity = np.where(np.isfinite(r), np.abs(np.sum(normals * (d @ R.T), axis=1)), 0.0)
        xyz = d * r[:, None]
        shape = self.directions.shape[:2]
        return {
            "x": xyz[:, 0].reshape(shape),
            "y": xyz[:, 1].reshape(shape),
            "z": xyz[:, 2].reshape(shape),
            "intensity": intensity.reshape(shape),
        }


def lidar_to_world(cam_to_world: np.ndarray) -> np.ndarray:
    """The LiDAR's pose for a camera pose: both hang rigidly off base_link."""
    return cam_to_world @ OPTICAL_TO_BASE @ BASE_TO_LIDAR


# --- writers -----------------------------------------------------------------------------------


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
    options = _Options(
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
class _Options:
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


def _depth_payload(depth: np.ndarray, o: _Options) -> tuple[str, object, str]:
    """('compressed', data, format) or ('raw', pixels, encoding) for one depth image."""
    if o.compressed_depth:
        data, fmt = encode_compressed_depth(depth, o.depth_encoding, o.compressed_depth, o.depth_max, o.z0)
        return "compressed", data, fmt
    if o.depth_encoding == "16UC1":
        return "raw", depth_to_mm(depth), "16UC1"
    return "raw", np.where(depth > 0, depth, np.nan).astype(np.float32), "32FC1"


def _write_ros2(scan: Scan, stamps: dict[int, int], f: BinaryIO, o: _Options) -> None:
    log = Ros2LogWriter(f)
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
            log.write(LIDAR_TOPIC, "sensor_msgs/msg/PointCloud2", ros_pointcloud2(stamp, LIDAR, sweep), log_time)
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
    log.finish()


def _write_foxglove(scan: Scan, stamps: dict[int, int], f: BinaryIO, o: _Options) -> None:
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
            mm = depth_to_mm(frame.depth)
            mm[mm > o.depth_max * 1000] = 0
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
