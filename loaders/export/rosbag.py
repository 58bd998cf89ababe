"""Write a `Scan` as a ROS bag with rosbags' own writers: rosbag2 sqlite3 (a `.db3` file or a rosbag2
folder) or ROS 1 (`.bag`). The messages are the MCAP exporter's ROS 2 profile (`mcap.write_ros2_messages`:
RealSense-style topics, CameraInfo, a TF tree map → odom → base_link → camera), built by rosbags'
typestores (Humble for rosbag2, Noetic for ROS 1) and serialised by them (CDR, ROS 1).

The output appears only when complete: a `.db3` or `.bag` is written under a temporary name and renamed,
a rosbag2 folder is written in a temporary folder and renamed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from loaders.export.mcap import RosOptions, frame_stamps, write_ros2_messages
from search3d_rec.errors import InputError
from search3d_rec.scan import Scan

FORMATS = ("db3", "rosbag2", "bag")


def build_message(store, type_name: str, value):
    """A rosbags message object of `type_name` from the exporter's plain dict (field names matched without
    case, so `k` fills ROS 1's `K`; missing fields get zeros, e.g. ROS 1's `header.seq`)."""
    from rosbags.interfaces import Nodetype

    cls = store.types[type_name]
    _, fields = store.fielddefs[type_name]
    given = {str(k).lower(): v for k, v in (value or {}).items()}

    def convert(desc, v):
        node, detail = desc
        if node == Nodetype.NAME:
            return build_message(store, detail, v)
        if node == Nodetype.BASE:
            kind = detail[0]
            if kind == "string":
                return "" if v is None else str(v)
            if kind == "bool":
                return bool(v)
            if kind.startswith("float"):
                return 0.0 if v is None else float(v)
            return 0 if v is None else int(v)
        sub, length = detail
        if sub[0] == Nodetype.BASE and sub[1][0] not in ("string",):
            dtype = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8}.get(sub[1][0], sub[1][0])
            if v is None:
                return np.zeros(length, dtype)
            if isinstance(v, bytes | bytearray | memoryview):
                return np.frombuffer(bytes(v), np.uint8).astype(dtype, copy=False)
            return np.asarray(v, dtype=dtype)
        return [convert(sub, item) for item in (v or [])]

    return cls(**{name: convert(desc, given.get(name.lower())) for name, desc in fields})


class RosbagLogWriter:
    """`write(topic, type, message dict, log_time)` into a rosbags Writer (rosbag2 or ROS 1)."""

    def __init__(self, writer, store, ros1: bool) -> None:
        self._writer, self._store, self._ros1 = writer, store, ros1
        self._connections: dict[str, object] = {}

    def write(self, topic: str, datatype: str, message: dict, log_time: int) -> None:
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._connections[topic] = self._writer.add_connection(topic, datatype, typestore=self._store)
        msg = build_message(self._store, datatype, message)
        data = self._store.serialize_ros1(msg, datatype) if self._ros1 else self._store.serialize_cdr(msg, datatype)
        self._writer.write(conn, int(log_time), data)


def export_rosbag(
    scan: Scan,
    path: str | os.PathLike,
    fmt: str | None = None,
    compressed: bool = False,
    compressed_depth: str | None = None,
    *,
    depth_encoding: str = "16UC1",
    jpeg_quality: int = 90,
    depth_max: float = 10.0,
    drift: bool = True,
    depth_delay_ns: int = 0,
    start_ns: int = 1_700_000_000 * 1_000_000_000,
    fps: float = 30.0,
    latency_ns: int = 3_000_000,
    ros1_compression: str | None = None,
) -> Path:
    """Write `scan` as a bag and return its path: fmt "db3" (one sqlite3 file), "rosbag2" (a rosbag2
    folder: metadata.yaml + sqlite3 storage) or "bag" (ROS 1; `ros1_compression` None, "lz4" or "bz2");
    by default from the suffix (.db3, .bag, else a folder). The other options are `export_mcap`'s."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    fmt = fmt or {".db3": "db3", ".bag": "bag"}.get(path.suffix.lower(), "rosbag2")
    if fmt not in FORMATS:
        raise InputError(f"fmt must be one of {', '.join(FORMATS)}, not {fmt!r}")
    if depth_encoding not in ("16UC1", "32FC1"):
        raise InputError(f"depth_encoding must be '16UC1' or '32FC1', not {depth_encoding!r}")
    if compressed_depth not in (None, "png", "rvl"):
        raise InputError(f"compressed_depth must be None, 'png' or 'rvl', not {compressed_depth!r}")
    options = RosOptions(
        compressed, compressed_depth, depth_encoding, jpeg_quality, depth_max, 100.0, drift, depth_delay_ns,
        latency_ns,
    )
    stamps = frame_stamps(scan, start_ns, fps)
    ros1 = fmt == "bag"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.types:  # Noetic's store lacks tf2_msgs: its one-line definition
        from rosbags.typesys import get_types_from_msg

        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    path.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        target = work / path.name
        if ros1:
            from rosbags.rosbag1 import Writer

            writer = Writer(target)
            if ros1_compression:
                writer.set_compression(Writer.CompressionFormat[ros1_compression.upper()])
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            writer = Writer(target, version=9, storage_plugin=StoragePlugin.SQLITE3)
        with writer:
            write_ros2_messages(scan, stamps, RosbagLogWriter(writer, store, ros1), options)
        if fmt == "db3":
            target = target / f"{path.name}.db3" if (target / f"{path.name}.db3").exists() else next(target.glob("*.db3"))
        _replace(target, path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return path


def _replace(src: Path, dst: Path) -> None:
    """Move a finished file or folder onto `dst` (an existing one is replaced only now)."""
    if dst.is_dir() and not dst.is_symlink():
        shutil.rmtree(dst)
    os.replace(src, dst)
