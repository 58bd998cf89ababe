"""One pass over an MCAP log → `LogIndex` (per topic: stamps and message positions, never pixels; camera
calibrations; TF; pose topics; damage), cached while the files are unchanged."""

from __future__ import annotations

import io
import logging
import os
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from loaders.mcap.decode import (
    DEPTH_ENCODINGS,
    CameraModel,
    MessageDecoders,
    camera_model,
    cdr_header,
    decode_image,
    frame_id_of,
    pose_of,
    stamp_ns,
    transforms_of,
)
from loaders.tf_tree import TfBuffer, clean_frame
from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")


MAGIC = b"\x89MCAP0\r\n"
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
PROBE_MESSAGES = 20  # image messages tried per topic to learn its format (a damaged first one is skipped)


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
    size: tuple[int, int] | None = None  # (W, H) of the first decodable image
    role: str = ""  # "color" | "depth" for image topics
    problem: str = ""  # why no image of the first PROBE_MESSAGES could be decoded ('' once one decodes)
    probes: int = 0  # messages decoded to find the format (until one decodes)


@dataclass
class Damage:
    truncated: list[str] = field(default_factory=list)
    bad_chunks: int = 0
    bad_chunk_bytes: int = 0
    undecodable: Counter = field(default_factory=Counter)  # topic → messages that failed to decode
    reported: bool = False  # the warning line was logged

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
        decoders = MessageDecoders()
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
    index: LogIndex, channel: tuple[str, object, str], data: bytes, ref: MsgRef, decoders: MessageDecoders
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
            probing = info.size is None and info.probes < PROBE_MESSAGES
            if encoding == "cdr" and info.refs and not probing:  # stamp without decoding the pixels
                stamp, _ = cdr_header(data)
            else:
                msg = decoders.decode(schema, encoding, data)
                stamp = stamp_ns(msg)
                if probing:  # the format comes from the first decodable message, not the first one
                    info.probes += 1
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
    """Encoding, frame, size and role of an image topic, from a message; a message that does not decode
    leaves the topic undescribed (the next one is tried) and is skipped, counted, when frames are read."""
    encoding = str(getattr(msg, "format", None) or getattr(msg, "encoding", ""))
    try:
        role, pixels = decode_image(msg)
    except Exception as err:  # unsupported encoding or bad data: guess the role from the name
        if not info.problem:
            info.problem = str(err)
            info.encoding, info.frame_id = encoding, frame_id_of(msg)
            info.role = "depth" if "depth" in info.topic.lower() or encoding in DEPTH_ENCODINGS else "color"
        return
    info.encoding, info.frame_id, info.problem = encoding, frame_id_of(msg), ""
    info.role, info.size = role, (int(pixels.shape[1]), int(pixels.shape[0]))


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
    return index


def report_damage(index: LogIndex) -> None:
    """One warning line about a damaged log that is still used (once per index); a log that cannot be
    used says so in its error instead."""
    damage = index.damage.summary()
    if damage and not index.damage.reported:
        index.damage.reported = True
        kept = sum(t.count for t in index.topics.values())
        log.warning("%s: damaged log, reading what is readable (%d messages): %s", index.name, kept, damage)
