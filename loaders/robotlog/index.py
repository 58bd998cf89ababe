"""The index of a robot log, whatever container it came in: per topic the header stamps and positions of
its messages (never pixels), camera calibrations, TF, pose topics, damage.

A container (MCAP in `loaders.mcap`, rosbag2 / ROS 1 bags in `loaders.rosbag`) walks its records once and
hands every message to `index_message` with its topic, type name and a way to decode it; `finish_index`
sorts what was collected. Pixels are read later through `LogIndex.messages`, the container's random-access
reader (`messages(index).decode(ref)` → the decoded message of one `MsgRef`).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from loaders.robotlog.decode import (
    DEPTH_ENCODINGS,
    CameraModel,
    camera_model,
    decode_image,
    frame_id_of,
    pose_of,
    stamp_ns,
    transforms_of,
)
from loaders.tf_tree import TfBuffer, clean_frame

log = logging.getLogger("search3d_rec")

KINDS = {  # type name with "/msg/" removed → what the loader does with it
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
    "tf/tfMessage": "tf",  # ROS 1 before tf2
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


def kind_of(type_name: str) -> str | None:
    """What the loader does with messages of a type ("sensor_msgs/msg/Image" and "sensor_msgs/Image" alike)."""
    return KINDS.get(type_name.replace("/msg/", "/"))


class MsgRef(NamedTuple):
    """Where one message lives, in the container's terms (MCAP: file, record offset, slot in the chunk
    (-1: not chunked); rosbags: see `loaders.rosbag.source`), its log time and its header stamp."""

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
    depth_scale: float = 1.0  # factor on the decoded depth (a RealSense "Depth Units" other than 1 mm)


@dataclass
class Damage:
    truncated: list[str] = field(default_factory=list)
    bad_chunks: int = 0
    bad_chunk_bytes: int = 0
    undecodable: Counter = field(default_factory=Counter)  # topic → messages that failed to decode
    notes: list[str] = field(default_factory=list)  # other container-level damage, one phrase each
    reported: bool = False  # the warning line was logged

    def summary(self) -> str:
        parts = list(self.truncated)
        if self.bad_chunks:
            parts.append(
                f"{self.bad_chunks} chunk(s) ({self.bad_chunk_bytes} bytes) failed their CRC or did "
                "not decompress and were skipped"
            )
        parts += self.notes
        if self.undecodable:
            parts.append(
                "undecodable messages: " + ", ".join(f"{t} ×{n}" for t, n in self.undecodable.items())
            )
        return "; ".join(parts)


@dataclass
class LogIndex:
    files: list[Path]
    container: str = "mcap"  # the loader that reads it: mcap | rosbag2 | rosbag1
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    camera_infos: dict[str, list[tuple[int, CameraModel]]] = field(default_factory=dict)
    tf: TfBuffer = field(default_factory=TfBuffer)
    tf_samples: int = 0
    foxglove_edges: dict[str, list] = field(default_factory=dict)  # child → [samples, (parent, t, q)]
    poses: dict[str, list[tuple[int, str, str, np.ndarray]]] = field(default_factory=dict)
    damage: Damage = field(default_factory=Damage)
    # the container's random-access reader: `messages(index)` → object with `.decode(ref)` and `.close()`
    messages: Callable[[LogIndex], Any] | None = None
    extra: dict = field(default_factory=dict)  # container state the reader needs (channels, types, …)
    conversions: list[str] = field(default_factory=list)  # conventions converted while indexing

    @property
    def name(self) -> str:
        return self.files[0].parent.name if len(self.files) > 1 else self.files[0].name


def index_message(
    index: LogIndex,
    topic: str,
    type_name: str,
    ref: MsgRef,
    decode: Callable[[], Any],
    header: Callable[[], tuple[int, str]] | None = None,
) -> None:
    """Add one message: counted on its topic, and (by its kind) its stamp and position, calibration, TF
    or pose recorded. `decode()` decodes it; `header()` reads only (stamp, frame_id), where the container
    can do that without decoding the pixels. A message that fails to decode is counted, never raised."""
    info = index.topics.get(topic)
    if info is None:
        info = index.topics[topic] = TopicInfo(topic, type_name, kind_of(type_name))
        info.first_log = ref.log_time
    info.count += 1
    info.first_log, info.last_log = min(info.first_log, ref.log_time), max(info.last_log, ref.log_time)
    if info.kind is None:
        return
    try:
        if info.kind == "pointcloud":  # stamp and frame from the header; points read when used
            stamp, frame = header() if header is not None else _stamp_frame(decode())
            if not info.refs:
                info.frame_id = clean_frame(frame)
            info.refs.append(ref._replace(stamp=stamp))
            return
        if info.kind in IMAGE_KINDS:
            probing = info.size is None and info.probes < PROBE_MESSAGES
            if header is not None and info.refs and not probing:  # stamp without decoding the pixels
                stamp, _ = header()
            else:
                msg = decode()
                stamp = stamp_ns(msg)
                if probing:  # the format comes from the first decodable message, not the first one
                    info.probes += 1
                    _describe_image(info, msg)
            info.refs.append(ref._replace(stamp=stamp))
            return
        msg = decode()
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
                if type_name.startswith("foxglove"):
                    seen = index.foxglove_edges.setdefault(clean_frame(child), [0, (parent, t, q)])
                    seen[0] += 1
        elif info.kind == "pose":
            index.poses.setdefault(topic, []).append(pose_of(msg))
    except Exception:  # a malformed message: count it, keep going
        index.damage.undecodable[topic] += 1


def _stamp_frame(msg) -> tuple[int, str]:
    return stamp_ns(msg), frame_id_of(msg)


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


def finish_index(index: LogIndex) -> LogIndex:
    """Sort what `index_message` collected (refs by stamp, calibrations by stamp); a Foxglove transform
    sent only once holds at all times (Foxglove keeps a transform until it is replaced)."""
    for info in index.topics.values():
        info.refs.sort(key=lambda r: r.stamp)
    for models in index.camera_infos.values():
        models.sort(key=lambda sm: sm[0])
    for child, (samples, (parent, t, q)) in index.foxglove_edges.items():
        if samples == 1:
            index.tf.add(parent, child, 0, t, q, static=True)
    return index


def report_damage(index: LogIndex) -> None:
    """One warning line about a damaged log that is still used (once per index); a log that cannot be
    used says so in its error instead."""
    damage = index.damage.summary()
    if damage and not index.damage.reported:
        index.damage.reported = True
        kept = sum(t.count for t in index.topics.values())
        log.warning("%s: damaged log, reading what is readable (%d messages): %s", index.name, kept, damage)
