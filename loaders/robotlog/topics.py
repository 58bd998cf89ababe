"""The topic plan: which image, calibration, pose and LiDAR topics of a log make the frames, how colour
and depth pair up, and where each frame's pose comes from."""

from __future__ import annotations

import copy
from collections import Counter
from dataclasses import dataclass

import numpy as np

from loaders.kiss_icp import LIDAR_POSE_SOURCE
from loaders.robotlog.decode import CameraModel
from loaders.robotlog.index import IMAGE_KINDS, LogIndex, MsgRef, TopicInfo
from loaders.tf_tree import TfBuffer, TfLookupError, clean_frame
from loaders.timesync import associate as associate_stamps
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, scale_intrinsics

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
    if not images and index.damage.summary():
        messages = sum(t.count for t in index.topics.values())
        raise InputError(
            f"{index.name} is damaged and no image could be read from it ({messages} readable messages): "
            f"{index.damage.summary()}; re-copy or re-record the log"
        )
    if not images:
        raise InputError(
            f"{index.name} has no image topics (sensor_msgs Image/CompressedImage, foxglove "
            f"RawImage/CompressedImage), so there is nothing to segment; topics present: "
            f"{', '.join(sorted(index.topics)) or 'none'}"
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
        raise InputError(
            f"{chosen.topic}: none of its first {chosen.probes} image(s) decodes ({chosen.problem}); "
            "check the topic's encoding or name another topic"
        )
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
    if world is None and all(static for _, _, static, _ in tf.edges()):
        return tf, None, ""  # only sensor mounts (or no TF at all): the frames have no poses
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
            K_of[model] = scale_intrinsics(output_K(model, color), color.size, target)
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
        color,
        depth,
        color_info,
        depth_info,
        aligned,
        world,
        pose_source,
        target,
        infos,
        frames,
        +skipped,
        lidar,
    )


# --- LiDAR odometry poses ----------------------------------------------------------------------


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


def _span(refs: list[MsgRef]) -> str:
    return f"[{refs[0].stamp / 1e9:.3f}, {refs[-1].stamp / 1e9:.3f}] s" if refs else "[]"


def _tf_span(tf: TfBuffer, frame: str) -> str:
    span = tf.time_range(frame)
    return "all time (static)" if span is None else f"[{span[0] / 1e9:.3f}, {span[1] / 1e9:.3f}] s"


def output_K(model: CameraModel, image: TopicInfo) -> np.ndarray:
    """K of an image after undistortion: P for rectified topics and distorted calibrations, else K."""
    rectified = "rect" in image.topic.lower()
    return model.matrix("P" if rectified or model.distorted else "K", image.size)
