"""ROS 2 (CDR) and Foxglove (protobuf) MCAP logs → `Scan` (loader "mcap").

One pass over the file(s) builds a small index: per image topic the header stamp and the position of
every message (never its bytes), the camera calibrations (deduplicated), the TF tree and any pose
topics. Pixels are read lazily: `read_pixels` seeks to the one chunk holding the message.

Choices, in the order they are made:
* topics — colour and depth image topics of one camera namespace (aligned_depth_to_color preferred,
  raw preferred over compressed), and the CameraInfo/CameraCalibration of the same namespace or frame;
  options `rgb_topic`, `depth_topic`, `camera_info_topic`, `depth_info_topic` override.
* pairing — colour and depth by header stamp: all pairs closer than `sync_tolerance` (s, default 0.02),
  accepted greedily by |Δt|, each message used once (TUM associate.py).
* time — a frame is the colour image's: `FrameInfo.timestamp` is the colour header stamp and the pose is
  the colour optical frame's at that stamp. Aligned depth carries the colour stamp anyway; unaligned
  depth is registered into the colour camera with T_colour←depth composed through the world at the two
  stamps (so camera motion between them is compensated).
* pose — TF (`/tf`, `/tf_static`; Foxglove FrameTransform(s)) from the colour frame up to the root of its
  tree (`world_frame` overrides), interpolated, never extrapolated; frames outside TF are skipped and
  counted. Transforms on a `*tf_static` topic hold at all times, and so does a Foxglove transform sent
  only once (Foxglove keeps a transform until it is replaced). Without TF, a PoseStamped/Odometry topic
  (`pose_topic`; used by itself when it is the only one) gives the pose of the camera rig's root frame
  (Odometry: of its child_frame_id), composed with any static TF down to the camera. Without either, or
  when `lidar_topic` is given, a sensor_msgs/PointCloud2 LiDAR topic whose frame TF connects to the
  camera gives the poses: KISS-ICP LiDAR odometry, interpolated at the colour stamps and composed with
  the LiDAR → camera transform (`loaders.kiss_icp.lidar_poses_for_scan`); the poses are then in the
  first LiDAR scan's frame.
* damage — a truncated file is read up to the cut, chunks failing their CRC are skipped; both are
  reported in one warning line and in `scan.metadata["damage"]`.
* pixels — colour RGB at the depth image's resolution (K scaled accordingly), undistorted with the
  calibration (plumb_bob, rational_polynomial, equidistant) into the projection matrix P's camera;
  `*rect*` topics use P and no distortion.
"""

from __future__ import annotations

import copy
import io
import logging
import os
import struct
import threading
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from loaders.kiss_icp import LIDAR_POSE_SOURCE, LIDAR_SETTINGS, KissIcpSettings, lidar_odometry
from loaders.mcap_decode import (
    DEPTH_ENCODINGS,
    CameraModel,
    camera_model,
    cdr_header,
    decode_image,
    frame_id_of,
    pointcloud2_points,
    pose_of,
    register_depth,
    remap,
    resize_to,
    stamp_ns,
    transforms_of,
    undistort_maps,
)
from loaders.registry import register
from loaders.tf_tree import TfBuffer, TfLookupError, clean_frame
from loaders.timesync import associate as associate_stamps
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, scale_intrinsics

log = logging.getLogger("search3d_rec")

MAGIC = b"\x89MCAP0\r\n"
OPTIONS = (
    "rgb_topic",
    "depth_topic",
    "camera_info_topic",
    "depth_info_topic",
    "world_frame",
    "pose_topic",
    "sync_tolerance",
    "lidar_topic",
)
KINDS = {  # schema name with "/msg/" removed → what the loader does with it
    "sensor_msgs/Image": "image",
    "foxglove.RawImage": "image",
    "foxglove_msgs/RawImage": "image",
    "sensor_msgs/CompressedImage": "compressed",
    "foxglove.CompressedImage": "compressed",
    "foxglove_msgs/CompressedImage": "compressed",
    "sensor_msgs/CameraInfo": "camera_info",
    "foxglove.CameraCalibration": "camera_info",
    "foxglove_msgs/CameraCalibration": "camera_info",
    "tf2_msgs/TFMessage": "tf",
    "foxglove.FrameTransform": "tf",
    "foxglove.FrameTransforms": "tf",
    "foxglove_msgs/FrameTransform": "tf",
    "foxglove_msgs/FrameTransforms": "tf",
    "geometry_msgs/PoseStamped": "pose",
    "geometry_msgs/PoseWithCovarianceStamped": "pose",
    "nav_msgs/Odometry": "pose",
    "sensor_msgs/PointCloud2": "pointcloud",
}
IMAGE_KINDS = ("image", "compressed")


# --- input files -------------------------------------------------------------------------------


def log_files(path: str | os.PathLike) -> list[Path]:
    """The .mcap file itself, or a rosbag2 directory's split files in order (name_0, name_1, …)."""
    p = Path(path)
    if p.is_dir():
        files = list(p.glob("*.mcap"))

        def order(f: Path) -> tuple[int, str]:
            tail = f.stem.rsplit("_", 1)[-1]
            return (int(tail) if tail.isdigit() else -1, f.name)

        return sorted(files, key=order)
    return [p]


def detect(path: str) -> bool:
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file() and any(p.glob("*.mcap"))
    return p.suffix.lower() == ".mcap"


# --- the index ---------------------------------------------------------------------------------


class MsgRef(NamedTuple):
    """Where one message lives: file, record offset, position inside the chunk (-1: not chunked)."""

    file: int
    offset: int
    slot: int
    log_time: int
    stamp: int


@dataclass
class TopicInfo:
    topic: str
    schema: str
    kind: str | None
    count: int = 0
    first_log: int = 0
    last_log: int = 0
    refs: list[MsgRef] = field(default_factory=list)  # image and point-cloud topics only
    encoding: str = ""  # image encoding or compressed format of the first message
    frame_id: str = ""
    size: tuple[int, int] | None = None  # (W, H) of the first image
    role: str = ""  # "color" | "depth" for image topics
    problem: str = ""  # why the first image could not be decoded


@dataclass
class Damage:
    truncated: list[str] = field(default_factory=list)
    bad_chunks: int = 0
    bad_chunk_bytes: int = 0
    undecodable: Counter = field(default_factory=Counter)  # topic → messages that failed to decode

    def summary(self) -> str:
        parts = list(self.truncated)
        if self.bad_chunks:
            parts.append(
                f"{self.bad_chunks} chunk(s) ({self.bad_chunk_bytes} bytes) failed their CRC or did "
                "not decompress and were skipped"
            )
        if self.undecodable:
            parts.append(
                "undecodable messages: " + ", ".join(f"{t} ×{n}" for t, n in self.undecodable.items())
            )
        return "; ".join(parts)


@dataclass
class LogIndex:
    files: list[Path]
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    camera_infos: dict[str, list[tuple[int, CameraModel]]] = field(default_factory=dict)
    tf: TfBuffer = field(default_factory=TfBuffer)
    tf_samples: int = 0
    foxglove_edges: dict[str, list] = field(default_factory=dict)  # child → [samples, (parent, t, q)]
    poses: dict[str, list[tuple[int, str, str, np.ndarray]]] = field(default_factory=dict)
    channels: list[dict[int, tuple[str, object, str]]] = field(
        default_factory=list
    )  # per file: id → (topic, schema, enc)
    damage: Damage = field(default_factory=Damage)

    @property
    def name(self) -> str:
        return self.files[0].parent.name if len(self.files) > 1 else self.files[0].name


def _records(f, size: int, name: str, damage: Damage) -> Iterator[tuple[int, int, bytes]]:
    """(offset, opcode, body) of each top-level record of the data section; stops at DataEnd/Footer or
    where the file is cut off (noted in `damage`)."""
    from mcap.opcode import Opcode

    f.seek(0)
    if f.read(8) != MAGIC:
        raise InputError(
            f"{name} is not an MCAP file (no MCAP magic at its start); expected a .mcap log "
            "or a rosbag2 folder with metadata.yaml"
        )
    offset = 8
    while True:
        head = f.read(9)
        if len(head) < 9:
            break
        opcode, length = struct.unpack("<BQ", head)
        if opcode == Opcode.FOOTER:
            return
        if length > size - offset - 9:
            break
        body = f.read(length)
        yield offset, opcode, body
        offset += 9 + length
        if opcode == Opcode.DATA_END:
            return
    damage.truncated.append(
        f"{name} is truncated at byte {offset} of {size} (no footer: the recording was cut "
        f"off); {size - offset} trailing bytes could not be read"
    )


class _Decoders:
    """Message decoders for one file (schema ids are per file)."""

    def __init__(self) -> None:
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        self._factories = (Ros2Decoders(), ProtobufDecoders())
        self._cache: dict[int, object] = {}

    def decode(self, schema, message_encoding: str, data: bytes):
        fn = self._cache.get(schema.id)
        if fn is None:
            fn = next(
                (d for fac in self._factories if (d := fac.decoder_for(message_encoding, schema))), None
            )
            if fn is None:
                raise ValueError(f"no decoder for {schema.name} ({message_encoding})")
            self._cache[schema.id] = fn
        return fn(data)


def build_index(files: list[Path]) -> LogIndex:
    """One pass over the log's records (see the module docstring)."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import breakup_chunk

    index = LogIndex(files=files)
    for file_i, path in enumerate(files):
        schemas: dict[int, Schema] = {}
        channels: dict[int, tuple[str, object, str]] = {}
        index.channels.append(channels)
        decoders = _Decoders()
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            for offset, opcode, body in _records(f, size, path.name, index.damage):
                stream = ReadDataStream(io.BytesIO(body))
                if opcode == Opcode.CHUNK:
                    try:
                        records = breakup_chunk(Chunk.read(stream), validate_crc=True)
                    except Exception:  # CRC mismatch, corrupt compression, cut-off chunk records
                        index.damage.bad_chunks += 1
                        index.damage.bad_chunk_bytes += len(body)
                        continue
                    located = [(r, offset, slot) for slot, r in enumerate(records)]
                elif opcode == Opcode.MESSAGE:
                    located = [(Message.read(stream, len(body)), offset, -1)]
                elif opcode == Opcode.SCHEMA:
                    located = [(Schema.read(stream), offset, -1)]
                elif opcode == Opcode.CHANNEL:
                    located = [(Channel.read(stream), offset, -1)]
                else:
                    continue
                for record, rec_offset, slot in located:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = (
                            record.topic,
                            schemas.get(record.schema_id),
                            record.message_encoding,
                        )
                    elif isinstance(record, Message) and record.channel_id in channels:
                        ref = MsgRef(file_i, rec_offset, slot, record.log_time, 0)
                        _index_message(index, channels[record.channel_id], record.data, ref, decoders)
    for info in index.topics.values():
        info.refs.sort(key=lambda r: r.stamp)
    for models in index.camera_infos.values():
        models.sort(key=lambda sm: sm[0])
    for child, (samples, (parent, t, q)) in index.foxglove_edges.items():
        if samples == 1:  # Foxglove holds a transform until it changes: one sample means "always"
            index.tf.add(parent, child, 0, t, q, static=True)
    return index


def _index_message(
    index: LogIndex, channel: tuple[str, object, str], data: bytes, ref: MsgRef, decoders: _Decoders
) -> None:
    topic, schema, encoding = channel
    name = schema.name.replace("/msg/", "/") if schema is not None else ""
    info = index.topics.get(topic)
    if info is None:
        info = index.topics[topic] = TopicInfo(topic, schema.name if schema else "", KINDS.get(name))
        info.first_log = ref.log_time
    info.count += 1
    info.first_log, info.last_log = min(info.first_log, ref.log_time), max(info.last_log, ref.log_time)
    if info.kind is None:
        return
    try:
        if info.kind == "pointcloud":  # stamp and frame from the CDR header; points read when used
            stamp, frame = cdr_header(data)
            if not info.refs:
                info.frame_id = clean_frame(frame)
            info.refs.append(ref._replace(stamp=stamp))
            return
        if info.kind in IMAGE_KINDS:
            if encoding == "cdr" and info.refs:  # stamp without decoding the pixels
                stamp, _ = cdr_header(data)
            else:
                msg = decoders.decode(schema, encoding, data)
                stamp = stamp_ns(msg)
                if not info.refs:
                    _describe_image(info, msg)
            info.refs.append(ref._replace(stamp=stamp))
            return
        msg = decoders.decode(schema, encoding, data)
        if info.kind == "camera_info":
            models = index.camera_infos.setdefault(topic, [])
            model = camera_model(msg)
            if not models or models[-1][1] != model:
                models.append((stamp_ns(msg), model))
        elif info.kind == "tf":
            static = topic.rstrip("/").endswith("tf_static")
            for stamp, parent, child, t, q in transforms_of(msg):
                index.tf.add(parent, child, stamp, t, q, static=static)
                index.tf_samples += 1
                if name.startswith("foxglove"):
                    seen = index.foxglove_edges.setdefault(clean_frame(child), [0, (parent, t, q)])
                    seen[0] += 1
        elif info.kind == "pose":
            index.poses.setdefault(topic, []).append(pose_of(msg))
    except Exception:  # a malformed message: count it, keep going
        index.damage.undecodable[topic] += 1


def _describe_image(info: TopicInfo, msg) -> None:
    """Encoding, frame, size and role of an image topic, from its first message."""
    info.encoding = str(getattr(msg, "format", None) or getattr(msg, "encoding", ""))
    info.frame_id = frame_id_of(msg)
    try:
        role, pixels = decode_image(msg)
        info.role, info.size = role, (int(pixels.shape[1]), int(pixels.shape[0]))
    except Exception as err:  # unsupported encoding or bad data: guess the role from the name
        info.problem = str(err)
        info.role = "depth" if "depth" in info.topic.lower() or info.encoding in DEPTH_ENCODINGS else "color"


# --- choosing topics ---------------------------------------------------------------------------


def namespace(topic: str) -> list[str]:
    """Camera namespace of an image or camera-info topic: /camera/color/image_raw/compressed → [camera, color]."""
    parts = [p for p in topic.split("/") if p]
    while parts and parts[-1] in ("compressed", "compressedDepth", "theora", "zstd", "ffmpeg"):
        parts.pop()
    if parts and (parts[-1].startswith("image") or parts[-1] in ("camera_info", "calibration")):
        parts.pop()
    return parts


def _common(a: list[str], b: list[str]) -> int:
    n = 0
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        n += 1
    return n


def _color_score(t: TopicInfo) -> float:
    name = t.topic.lower()
    score = 1000.0 * (not t.problem)
    score += 4 * any(w in name for w in ("color", "colour", "rgb"))
    score -= 4 * any(w in name for w in ("infra", "/ir", "fisheye", "thermal", "mono"))
    score -= 2 * (t.encoding in ("mono8", "8UC1"))
    return score + (t.kind == "image")


def _depth_score(t: TopicInfo, color: TopicInfo) -> float:
    score = 1000.0 * (not t.problem) + 10 * _common(namespace(t.topic), namespace(color.topic))
    score += 100 * (
        "aligned_depth_to_color" in t.topic or (t.frame_id != "" and t.frame_id == color.frame_id)
    )
    return score + (t.kind == "image")


def _topic_list(index: LogIndex, kinds: tuple[str, ...] | None = None) -> str:
    items = [f"{t.topic} ({t.schema})" for t in index.topics.values() if kinds is None or t.kind in kinds]
    return ", ".join(items) or "none"


def _pick_image(index: LogIndex, topic: str | None, role: str, color: TopicInfo | None = None) -> TopicInfo:
    images = [t for t in index.topics.values() if t.kind in IMAGE_KINDS and t.refs]
    if not images:
        raise InputError(
            f"{index.name} has no image topics (sensor_msgs/Image, sensor_msgs/CompressedImage, "
            f"foxglove.RawImage/CompressedImage); topics present: {_topic_list(index)}"
        )
    if topic:
        chosen = index.topics.get(topic)
        if chosen is None or chosen not in images:
            raise InputError(
                f"{role} topic {topic!r} is not an image topic of {index.name}; image topics: "
                f"{_topic_list(index, IMAGE_KINDS)}"
            )
    else:
        candidates = [t for t in images if t.role == role]
        if not candidates:
            option = "rgb_topic" if role == "color" else "depth_topic"
            raise InputError(
                f"{index.name} has no {role} image topic; image topics: {_topic_list(index, IMAGE_KINDS)} "
                f"(roles: {', '.join(f'{t.topic}={t.role}' for t in images)}); name one with {option}=…"
            )
        score = _color_score if role == "color" else (lambda t: _depth_score(t, color))
        chosen = max(candidates, key=score)
    if chosen.problem:
        raise InputError(f"{chosen.topic}: {chosen.problem}")
    return chosen


def _pick_info(index: LogIndex, image: TopicInfo, topic: str | None) -> str | None:
    """The camera-info topic that belongs to an image topic: named, same namespace, same frame, or the only one."""
    infos = [t for t in index.topics if t in index.camera_infos]
    if topic:
        if topic not in infos:
            raise InputError(
                f"camera-info topic {topic!r} has no CameraInfo/CameraCalibration messages; "
                f"camera-info topics: {', '.join(infos) or 'none'}"
            )
        return topic
    ns = namespace(image.topic)
    for rule in (
        lambda t: namespace(t) == ns,
        lambda t: index.camera_infos[t][0][1].frame_id == image.frame_id,
    ):
        match = [t for t in infos if rule(t)]
        if match:
            return match[0]
    return infos[0] if len(infos) == 1 else None


def model_at(models: list[tuple[int, CameraModel]], stamp: int) -> CameraModel:
    """The latest calibration at or before `stamp` (the first one for images that precede all)."""
    i = int(np.searchsorted([s for s, _ in models], stamp, side="right")) - 1
    return models[max(i, 0)][1]


def associate(a: np.ndarray, b: np.ndarray, tolerance_ns: int) -> list[tuple[int, int]]:
    """Pairs (i, j) of ns stamps closer than `tolerance_ns`, nearest-unique (see `loaders.timesync`)."""
    return associate_stamps(np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64), tolerance_ns)


# --- the plan: which messages make which frame -------------------------------------------------


@dataclass
class FramePlan:
    color: MsgRef
    depth: MsgRef
    color_model: CameraModel
    depth_model: CameraModel | None  # None when depth is aligned to colour and has no calibration of its own
    T_color_depth: np.ndarray | None  # None when depth is already in the colour camera


@dataclass
class Plan:
    color: TopicInfo
    depth: TopicInfo
    color_info: str
    depth_info: str | None
    aligned: bool
    world: str | None
    pose_source: str
    target_size: tuple[int, int]
    infos: list[FrameInfo]
    frames: dict[int, FramePlan]
    skipped: Counter
    lidar: TopicInfo | None = None  # poses come from LiDAR odometry on this topic


def _pose_tree(index: LogIndex, camera: str, options: dict) -> tuple[TfBuffer, str | None, str]:
    """(TF buffer, world frame, pose source description) for the camera frame."""
    tf = index.tf
    pose_topic = options.get("pose_topic")
    if not pose_topic and index.poses and (camera not in tf or not tf.is_dynamic_path(camera)):
        if len(index.poses) == 1:
            pose_topic = next(iter(index.poses))
    if pose_topic:
        if pose_topic not in index.poses:
            raise InputError(
                f"pose_topic {pose_topic!r} has no PoseStamped/Odometry messages; pose topics: "
                f"{', '.join(index.poses) or 'none'}"
            )
        tf = copy.deepcopy(tf)
        body_default = tf.root_of(camera)  # the rig's root: a PoseStamped gives its pose
        for child in {c or body_default for _, _, c, _ in index.poses[pose_topic]}:
            tf.remove_edge(child)
        for stamp, parent, child, T in index.poses[pose_topic]:
            tf.add_matrix(parent or "world", child or body_default, stamp, T)
    world = clean_frame(options.get("world_frame") or "") or None
    if len(tf) == 0 and world is None:
        return tf, None, ""
    root = tf.root_of(camera)
    if world is None:
        if camera not in tf or not tf.is_dynamic_path(camera):
            roots = sorted({tf.root_of(f) for f in tf.frames()})
            where = (
                f"it reaches only {root!r} through static edges"
                if camera in tf
                else "the camera frame is not in TF"
            )
            raise InputError(
                f"TF never connects the camera frame {camera!r} to a world frame ({where}); TF frames: "
                f"{', '.join(tf.frames())}; roots: {', '.join(roots)}; pass world_frame=… or pose_topic=…"
            )
        world = root
    elif world not in tf or tf.root_of(world) != root:
        raise InputError(
            f"world_frame {world!r} is not connected to the camera frame {camera!r}; TF frames: "
            f"{', '.join(tf.frames())}"
        )
    source = f"pose_topic:{pose_topic}" if pose_topic else "tf"
    return tf, world, f"{source} ({world} ← {camera})"


def make_plan(index: LogIndex, options: dict) -> Plan:
    """Choose topics, pair stamps, look up poses and intrinsics; raises InputError when nothing is usable."""
    color = _pick_image(index, options.get("rgb_topic"), "color")
    depth = _pick_image(index, options.get("depth_topic"), "depth", color)
    color_info = _pick_info(index, color, options.get("camera_info_topic"))
    if color_info is None:
        raise InputError(
            f"no CameraInfo/CameraCalibration for {color.topic} (camera-info topics: "
            f"{_topic_list(index, ('camera_info',))}); intrinsics are required: record "
            f"/{'/'.join(namespace(color.topic))}/camera_info or pass camera_info_topic=…"
        )
    aligned = depth.frame_id == color.frame_id or "aligned_depth_to_color" in depth.topic
    depth_info = _pick_info(index, depth, options.get("depth_info_topic"))
    if (
        depth_info is not None
        and index.camera_infos[depth_info][0][1].frame_id != depth.frame_id
        and not aligned
    ):
        depth_info = None
    if not aligned and depth_info is None:
        raise InputError(
            f"depth {depth.topic} (frame {depth.frame_id!r}) is not aligned to colour "
            f"(frame {color.frame_id!r}) and has no CameraInfo to register it with; record its "
            "camera_info, pass depth_info_topic=…, or use an aligned_depth_to_color topic"
        )
    for topic in {color_info, depth_info} - {None}:
        if index.camera_infos[topic][0][1].K[0] <= 0:
            raise InputError(
                f"{topic} is uncalibrated (K[0] = 0); calibrate the camera or pass camera_info_topic=…"
            )
    lidar = _lidar_route(index, color.frame_id, options)
    if lidar is None:
        tf, world, pose_source = _pose_tree(index, color.frame_id, options)
    else:
        tf, world, pose_source = index.tf, None, f"{LIDAR_POSE_SOURCE} ({lidar.topic})"
    tolerance = int(round(float(options.get("sync_tolerance", 0.02)) * 1e9))
    pairs = associate(
        np.array([r.stamp for r in color.refs]), np.array([r.stamp for r in depth.refs]), tolerance
    )
    if not pairs:
        raise InputError(
            f"no colour/depth pairs within {tolerance / 1e6:g} ms: {color.topic} stamps "
            f"{_span(color.refs)}, {depth.topic} stamps {_span(depth.refs)}; raise sync_tolerance=…"
        )
    target = depth.size or color.size
    skipped = Counter({"colour without depth": len(color.refs) - len(pairs)})
    infos: list[FrameInfo] = []
    frames: dict[int, FramePlan] = {}
    K_of: dict[CameraModel, np.ndarray] = {}
    for i, j in pairs:
        c, d = color.refs[i], depth.refs[j]
        cam_to_world = T_cd = None
        if world is not None:
            try:
                cam_to_world = tf.lookup(world, color.frame_id, c.stamp)
            except TfLookupError:
                skipped["no TF at the colour stamp"] += 1
                continue
        if not aligned:
            try:
                T_cd = (
                    np.linalg.inv(cam_to_world) @ tf.lookup(world, depth.frame_id, d.stamp)
                    if world
                    else tf.lookup(color.frame_id, depth.frame_id, c.stamp)
                )
            except TfLookupError:
                skipped["no TF from depth to colour"] += 1
                continue
        model = model_at(index.camera_infos[color_info], c.stamp)
        d_model = model_at(index.camera_infos[depth_info], d.stamp) if depth_info else None
        if model not in K_of:  # one K array per calibration, shared by its frames
            K_of[model] = scale_intrinsics(_output_K(model, color), color.size, target)
        K = K_of[model]
        n = len(infos)
        infos.append(FrameInfo(n, c.stamp, K, cam_to_world, target[0], target[1], name=str(c.stamp)))
        frames[n] = FramePlan(c, d, model, d_model, T_cd)
    if not infos:
        raise InputError(
            f"TF covers none of the {len(pairs)} colour/depth pairs ({', '.join(f'{n} {why}' for why, n in skipped.items() if n)}; "
            f"{color.frame_id} in {world}: TF spans {_tf_span(tf, color.frame_id)}, images {_span(color.refs)}); "
            "check /tf or pass pose_topic=…"
        )
    return Plan(
        color, depth, color_info, depth_info, aligned, world, pose_source, target, infos, frames, +skipped, lidar
    )


# --- LiDAR odometry poses ----------------------------------------------------------------------

ODOMETRY_FRAME = "kiss_icp_odom"


def lidar_topics(index: LogIndex) -> list[TopicInfo]:
    return [t for t in index.topics.values() if t.kind == "pointcloud" and t.refs]


def _connected(tf: TfBuffer, a: str, b: str) -> bool:
    return a == b or (a in tf and b in tf and tf.root_of(a) == tf.root_of(b))


def _lidar_route(index: LogIndex, camera: str, options: dict) -> TopicInfo | None:
    """The LiDAR topic to pose the camera from: `lidar_topic`, or — when neither TF nor a pose topic
    reaches the camera — the PointCloud2 topic (most scans first) whose frame TF connects to it."""
    if options.get("lidar_topic"):
        return pick_lidar_topic(index, options["lidar_topic"], camera)
    if options.get("pose_topic") or options.get("world_frame") or index.poses:
        return None
    if camera in index.tf and index.tf.is_dynamic_path(camera):
        return None
    usable = [t for t in lidar_topics(index) if _connected(index.tf, t.frame_id, camera)]
    return _most_scans(usable) if usable else None


def _most_scans(topics: list[TopicInfo]) -> TopicInfo:
    """The topic with the most messages (ties: the later name, so the choice is stable)."""
    return max(topics, key=lambda t: (len(t.refs), t.topic))


def pick_lidar_topic(index: LogIndex, topic: str | None, camera: str) -> TopicInfo:
    """The named PointCloud2 topic, or the log's (most scans first); InputError when there is none or its
    frame is not connected to the camera in TF."""
    clouds = lidar_topics(index)
    if not clouds:
        raise InputError(
            f"{index.name} has no sensor_msgs/PointCloud2 LiDAR topic to estimate camera poses from "
            f"(topics: {_topic_list(index)}); use `--poses kiss-icp` (depth odometry) or record a pose "
            "topic (pose_topic=…)"
        )
    if topic:
        chosen = next((t for t in clouds if t.topic == topic), None)
        if chosen is None:
            raise InputError(
                f"lidar_topic {topic!r} is not a PointCloud2 topic of {index.name}; PointCloud2 topics: "
                f"{', '.join(t.topic for t in clouds)}"
            )
    else:
        usable = [t for t in clouds if _connected(index.tf, t.frame_id, camera)] or clouds
        chosen = _most_scans(usable)
    if not _connected(index.tf, chosen.frame_id, camera):
        raise InputError(
            f"the LiDAR frame {chosen.frame_id!r} of {chosen.topic} is not connected to the camera frame "
            f"{camera!r} in TF; record the sensor mounts on /tf_static (e.g. base_link → {chosen.frame_id})"
        )
    return chosen


def _lidar_scans(index: LogIndex, topic: TopicInfo, bad: Counter) -> Iterator[tuple[int, np.ndarray, np.ndarray | None]]:
    """(stamp, points, per-point times) of each scan of a PointCloud2 topic; unreadable ones counted."""
    reader = MessageReader(index)
    try:
        for ref in topic.refs:
            try:
                points, times = pointcloud2_points(reader.decode(ref))
            except Exception as err:  # a malformed cloud: count it, keep going
                bad[f"unreadable PointCloud2 ({err})"] += 1
                continue
            yield ref.stamp, points, times
    finally:
        reader.close()


def lidar_camera_poses(
    index: LogIndex,
    topic: TopicInfo,
    camera: str,
    infos: list[FrameInfo],
    settings: KissIcpSettings = LIDAR_SETTINGS,
) -> tuple[list[FrameInfo], dict[str, int]]:
    """`infos` with cam_to_world = LiDAR odometry pose at the frame stamp (interpolated, never
    extrapolated) ∘ T_lidar_camera from TF, and the counts of frames left out (by reason)."""
    bad: Counter = Counter()
    stamps, poses, skipped_scans = lidar_odometry(_lidar_scans(index, topic, bad), settings)
    dropped = sum(bad.values()) + len(skipped_scans)
    if dropped:
        reasons = [*(f"{n} {why}" for why, n in bad.items()), *skipped_scans[:5]]
        log.warning("%s: LiDAR odometry skipped %d of %d scan(s): %s", topic.topic, dropped, len(topic.refs), "; ".join(reasons))
    if not stamps:
        raise InputError(f"{topic.topic}: no LiDAR scan could be registered; check the PointCloud2 messages")
    odometry = TfBuffer()
    lidar = topic.frame_id or ODOMETRY_FRAME + "_lidar"
    for stamp, T in zip(stamps, poses, strict=True):
        odometry.add_matrix(ODOMETRY_FRAME, lidar, stamp, T)
    out, skipped = [], Counter()
    for info in infos:
        try:
            T_odom_lidar = odometry.lookup(ODOMETRY_FRAME, lidar, info.timestamp)
        except TfLookupError:
            skipped["outside the LiDAR odometry's time range"] += 1
            continue
        try:
            T_lidar_camera = np.eye(4) if lidar == camera else index.tf.lookup(lidar, camera, info.timestamp)
        except TfLookupError:
            skipped["no TF from the LiDAR to the camera"] += 1
            continue
        out.append(replace(info, cam_to_world=T_odom_lidar @ T_lidar_camera))
    if not out:
        raise InputError(
            f"LiDAR odometry on {topic.topic} covers none of the {len(infos)} frames "
            f"({', '.join(f'{n} {why}' for why, n in skipped.items())}; scans {stamps[0] / 1e9:.3f}–"
            f"{stamps[-1] / 1e9:.3f} s); check the LiDAR stamps and its TF"
        )
    return out, dict(skipped)


def _span(refs: list[MsgRef]) -> str:
    return f"[{refs[0].stamp / 1e9:.3f}, {refs[-1].stamp / 1e9:.3f}] s" if refs else "[]"


def _tf_span(tf: TfBuffer, frame: str) -> str:
    span = tf.time_range(frame)
    return "all time (static)" if span is None else f"[{span[0] / 1e9:.3f}, {span[1] / 1e9:.3f}] s"


def _output_K(model: CameraModel, image: TopicInfo) -> np.ndarray:
    """K of an image after undistortion: P for rectified topics and distorted calibrations, else K."""
    rectified = "rect" in image.topic.lower()
    return model.matrix("P" if rectified or model.distorted else "K", image.size)


# --- reading pixels ----------------------------------------------------------------------------


class MessageReader:
    """Reads single messages by `MsgRef`: one open handle per file, the last chunks cached."""

    def __init__(self, index: LogIndex) -> None:
        self._index = index
        self._reset()

    def _reset(self) -> None:
        self._files: dict[int, object] = {}
        self._pid = os.getpid()
        self._chunks: dict[tuple[int, int], list] = {}
        self._decoders: dict[int, _Decoders] = {}
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:  # picklable: open files and decoders are recreated on demand
        return {"_index": self._index}

    def __setstate__(self, state: dict) -> None:
        self._index = state["_index"]
        self._reset()

    def _handle(self, file_i: int):
        if self._pid != os.getpid():  # forked: handles are not shared between processes
            self._files, self._pid = {}, os.getpid()
        if file_i not in self._files:
            self._files[file_i] = open(self._index.files[file_i], "rb")  # kept open while frames are read
        return self._files[file_i]

    def _record(self, ref: MsgRef):
        with self._lock:  # one seek + read at a time per reader
            return self._record_unlocked(ref)

    def _record_unlocked(self, ref: MsgRef):
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk, Message
        from mcap.stream_reader import breakup_chunk

        key = (ref.file, ref.offset)
        if ref.slot >= 0 and key in self._chunks:
            return self._chunks[key][ref.slot]
        f = self._handle(ref.file)
        f.seek(ref.offset)
        _, length = struct.unpack("<BQ", f.read(9))
        stream = ReadDataStream(io.BytesIO(f.read(length)))
        if ref.slot < 0:
            return Message.read(stream, length)
        records = breakup_chunk(Chunk.read(stream), validate_crc=True)
        if len(self._chunks) >= 2:
            self._chunks.pop(next(iter(self._chunks)))
        self._chunks[key] = records
        return records[ref.slot]

    def decode(self, ref: MsgRef):
        record = self._record(ref)
        _, schema, encoding = self._index.channels[ref.file][record.channel_id]
        with self._lock:
            decoders = self._decoders.setdefault(ref.file, _Decoders())
        return decoders.decode(schema, encoding, record.data)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}


class PixelReader:
    """`read_pixels(info)` for a plan: decode, undistort, register/resize to the output camera."""

    def __init__(self, index: LogIndex, plan: Plan) -> None:
        self._messages = MessageReader(index)
        self._plan = plan
        self._maps: dict[tuple, tuple] = {}

    def _undistort(
        self, image: np.ndarray, model: CameraModel, topic: TopicInfo, nearest: bool
    ) -> np.ndarray:
        if "rect" in topic.topic.lower() or not model.distorted:
            return image
        size = (image.shape[1], image.shape[0])
        key = (model, size)
        if key not in self._maps:
            self._maps[key] = undistort_maps(
                model.matrix("K", size), np.array(model.D), model.model, size, model.matrix("P", size)
            )
        return remap(image, self._maps[key], nearest)

    def _image(self, ref: MsgRef, want: str, topic: TopicInfo) -> np.ndarray:
        try:
            role, pixels = decode_image(self._messages.decode(ref))
        except InputError as err:
            raise FrameReadError(f"{topic.topic} @ {ref.stamp}: {err}") from None
        except Exception as err:
            raise FrameReadError(f"{topic.topic} @ {ref.stamp}: cannot read the message ({err})") from None
        if role != want:
            raise FrameReadError(f"{topic.topic} @ {ref.stamp}: expected a {want} image, got {role}")
        return pixels

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        plan = self._plan
        fp = plan.frames.get(info.index)
        if fp is None:
            raise FrameReadError(f"frame {info.index} is not in this log's index")
        size = plan.target_size
        color = self._image(fp.color, "color", plan.color)
        color = resize_to(
            self._undistort(color, fp.color_model, plan.color, nearest=False), size, nearest=False
        )
        depth = self._image(fp.depth, "depth", plan.depth)
        depth_model = fp.depth_model or fp.color_model
        depth = self._undistort(depth, depth_model, plan.depth, nearest=True)
        if fp.T_color_depth is None:
            depth = resize_to(depth, size, nearest=True)
        else:
            K_depth = _output_K(depth_model, plan.depth)
            K_depth = scale_intrinsics(K_depth, plan.depth.size, (depth.shape[1], depth.shape[0]))
            depth = register_depth(depth, K_depth, info.K, fp.T_color_depth, size)
        return color, depth


# --- public entry points -----------------------------------------------------------------------


def index_for(path: str | os.PathLike) -> LogIndex:
    """The log's index (one pass over its records, reused while the files are unchanged: opening a log
    and then posing it from its LiDAR reads it once); damage is logged in one warning line."""
    files = log_files(path)
    if not files:
        raise InputError(f"{path} holds no .mcap files; expected a .mcap log or a rosbag2 folder")
    for f in files:
        if not f.is_file():
            raise InputError(f"{f} does not exist; pass a .mcap file or a rosbag2 folder")
    return _index_of(tuple((str(f.resolve()), f.stat().st_size, f.stat().st_mtime_ns) for f in files))


@lru_cache(maxsize=4)
def _index_of(files: tuple[tuple[str, int, int], ...]) -> LogIndex:
    index = build_index([Path(f) for f, _, _ in files])
    damage = index.damage.summary()
    if damage:
        kept = sum(t.count for t in index.topics.values())
        log.warning("%s: damaged log, reading what is readable (%d messages): %s", index.name, kept, damage)
    return index


def _pose_from_lidar(index: LogIndex, plan: Plan, options: dict) -> None:
    """Fill the plan's poses from LiDAR odometry; frames it cannot pose are dropped and counted."""
    why = "lidar_topic given" if options.get("lidar_topic") else f"no TF reaches {plan.color.frame_id!r}"
    log.warning(
        "%s: %s; camera poses from KISS-ICP LiDAR odometry on %s (%d scans, frame %s)",
        index.name, why, plan.lidar.topic, len(plan.lidar.refs), plan.lidar.frame_id,
    )
    infos, skipped = lidar_camera_poses(index, plan.lidar, plan.color.frame_id, plan.infos)
    plan.frames = {k: plan.frames[info.index] for k, info in enumerate(infos)}
    plan.infos = [replace(info, index=k) for k, info in enumerate(infos)]
    plan.skipped.update(skipped)
    plan.world = ODOMETRY_FRAME


@register(
    "mcap", detect, "a ROS 2 / Foxglove .mcap log or a rosbag2 folder (metadata.yaml + *.mcap)", priority=10
)
def open_mcap(path: str, **options) -> Scan:
    """Open an MCAP log as a Scan; options: rgb_topic, depth_topic, camera_info_topic, depth_info_topic,
    world_frame, pose_topic, sync_tolerance (s), lidar_topic."""
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise InputError(
            f"unknown option(s) for the mcap loader: {', '.join(unknown)}; known: {', '.join(OPTIONS)}"
        )
    index = index_for(path)
    plan = make_plan(index, options)
    if plan.lidar is not None:
        _pose_from_lidar(index, plan, options)
    if plan.skipped:
        log.warning(
            "%s: skipped %d colour frame(s): %s",
            index.name,
            sum(plan.skipped.values()),
            ", ".join(f"{n} {why}" for why, n in plan.skipped.items()),
        )
    if plan.world is None and plan.lidar is None:
        log.warning(
            "%s: no TF, pose topic or PointCloud2 LiDAR topic reaches the camera, frames have no poses; "
            "use --poses kiss-icp (depth odometry) or record a pose topic (pose_topic=…)",
            index.name,
        )
    metadata = {
        "rgb_topic": plan.color.topic,
        "depth_topic": plan.depth.topic,
        "camera_info_topic": plan.color_info,
        "depth_info_topic": plan.depth_info,
        "depth_aligned": plan.aligned,
        "world_frame": plan.world,
        "camera_frame": plan.color.frame_id,
        "lidar_topics": [t.topic for t in lidar_topics(index)],
        "lidar_topic": plan.lidar.topic if plan.lidar else None,
        "lidar_frame": plan.lidar.frame_id if plan.lidar else None,
        "skipped": dict(plan.skipped),
        "damage": index.damage.summary(),
        "files": [str(f) for f in index.files],
    }
    name = Path(path).stem if Path(path).is_file() else Path(path).name
    return Scan(
        name,
        str(path),
        plan.infos,
        PixelReader(index, plan),
        metadata=metadata,
        loader="mcap",
        pose_source=plan.pose_source,
    )


def describe_mcap(path: str | os.PathLike, **options) -> dict:
    """Topics (type, count, rate, encoding, frame), TF frames, damage, and what auto-detection chose."""
    index = index_for(path)
    topics = []
    for t in sorted(index.topics.values(), key=lambda t: t.topic):
        span = (t.last_log - t.first_log) / 1e9
        topics.append(
            {
                "topic": t.topic,
                "type": t.schema,
                "count": t.count,
                "rate_hz": round((t.count - 1) / span, 2) if span > 0 else None,
                "encoding": t.encoding or None,
                "frame_id": t.frame_id or None,
                "size": list(t.size) if t.size else None,
                "role": t.role or None,
            }
        )
    first = min((t.first_log for t in index.topics.values()), default=0)
    last = max((t.last_log for t in index.topics.values()), default=0)
    out = {
        "path": str(path),
        "files": [str(f) for f in index.files],
        "messages": sum(t.count for t in index.topics.values()),
        "duration_s": (last - first) / 1e9,
        "topics": topics,
        "tf_frames": index.tf.frames(),
        "tf_edges": [{"parent": p, "child": c, "static": s, "samples": n} for p, c, s, n in index.tf.edges()],
        "damage": index.damage.summary() or None,
        "chosen": None,
        "problem": None,
    }
    try:
        plan = make_plan(index, options)
    except InputError as err:
        out["problem"] = str(err)
        return out
    out["chosen"] = {
        "rgb_topic": plan.color.topic,
        "depth_topic": plan.depth.topic,
        "camera_info_topic": plan.color_info,
        "depth_info_topic": plan.depth_info,
        "depth_aligned": plan.aligned,
        "camera_frame": plan.color.frame_id,
        "world_frame": ODOMETRY_FRAME if plan.lidar else plan.world,
        "pose_source": plan.pose_source,
        "lidar_topic": plan.lidar.topic if plan.lidar else None,
        "frames": len(plan.infos),
        "resolution": list(plan.target_size),
        "skipped": dict(plan.skipped),
    }
    return out
