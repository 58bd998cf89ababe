"""A robot log's index → a lazily read `Scan` (`open_log`), the one frame reader every container shares.

Choices, in the order they are made (`topics.make_plan`):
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
  counted. Without TF, a PoseStamped/Odometry topic (`pose_topic`) gives the pose of the camera rig's
  root frame, composed with any static TF down to the camera. Without either, or when `lidar_topic` is
  given, a PointCloud2 LiDAR topic whose frame TF connects to the camera gives the poses (KISS-ICP LiDAR
  odometry, `lidar`).
* pixels — colour RGB at the depth image's resolution (K scaled accordingly), undistorted with the
  calibration (plumb_bob, rational_polynomial, equidistant) into the projection matrix P's camera;
  `*rect*` topics use P and no distortion.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from loaders.kiss_icp import ODOMETRY_FRAME, lidar_camera_poses
from loaders.robotlog.decode import CameraModel, decode_image
from loaders.robotlog.index import LogIndex, MsgRef, TopicInfo, report_damage
from loaders.robotlog.lidar import LogLidar
from loaders.robotlog.topics import Plan, lidar_topics, make_plan, output_K
from loaders.robotlog.undistort import register_depth, remap, resize_to, undistort_maps
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, scale_intrinsics

log = logging.getLogger("search3d_rec")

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


class PixelReader:
    """`read_pixels(info)` for a plan: decode, undistort, register/resize to the output camera."""

    def __init__(self, index: LogIndex, plan: Plan) -> None:
        self.index = index
        self._messages = index.messages(index)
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
        if role == "depth" and topic.depth_scale != 1.0:
            pixels = pixels * np.float32(topic.depth_scale)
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
            K_depth = output_K(depth_model, plan.depth)
            K_depth = scale_intrinsics(K_depth, plan.depth.size, (depth.shape[1], depth.shape[0]))
            depth = register_depth(depth, K_depth, info.K, fp.T_color_depth, size)
        return color, depth


def _pose_from_lidar(index: LogIndex, plan: Plan, options: dict) -> None:
    """Fill the plan's poses from LiDAR odometry; frames it cannot pose are dropped and counted."""
    why = "lidar_topic given" if options.get("lidar_topic") else f"no TF reaches {plan.color.frame_id!r}"
    log.warning(
        "%s: %s; camera poses from KISS-ICP LiDAR odometry on %s (%d scans, frame %s)",
        index.name,
        why,
        plan.lidar.topic,
        len(plan.lidar.refs),
        plan.lidar.frame_id,
    )
    infos, skipped = lidar_camera_poses(LogLidar(index, plan.lidar, plan.color.frame_id), plan.infos)
    plan.frames = {k: plan.frames[info.index] for k, info in enumerate(infos)}
    plan.infos = [replace(info, index=k) for k, info in enumerate(infos)]
    plan.skipped.update(skipped)
    plan.world = ODOMETRY_FRAME


def check_options(loader: str, options: dict) -> None:
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise InputError(
            f"unknown option(s) for the {loader} loader: {', '.join(unknown)}; known: {', '.join(OPTIONS)}"
        )


def open_log(index: LogIndex, path: str, options: dict, loader: str) -> Scan:
    """The Scan of an indexed log: topics planned, damage and skips reported in one warning line each."""
    plan = make_plan(index, options)
    report_damage(index)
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
        "container": index.container,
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
        **conventions(index, plan),
    }
    name = Path(path).stem if Path(path).is_file() else Path(path).name
    return Scan(
        name,
        str(path),
        plan.infos,
        PixelReader(index, plan),
        metadata=metadata,
        loader=loader,
        pose_source=plan.pose_source,
    )


def conventions(index: LogIndex, plan: Plan) -> dict:
    """What `inspect` says about units and conventions: depth units, camera convention, conversions."""
    depth = plan.depth
    raw = depth.encoding.split(";")[0].strip() if depth.encoding else ""
    if raw in ("32FC1",) or "32FC1" in depth.encoding:
        units = "metres (32FC1)"
    else:
        units = f"{0.001 * depth.depth_scale:g} m per unit ({depth.encoding or 'uint16'})"
    converted = list(index.conversions)
    if not plan.aligned:
        converted.append(f"depth registered into the colour camera ({depth.frame_id} → {plan.color.frame_id})")
    if plan.depth.size and plan.color.size and plan.depth.size != plan.color.size:
        converted.append(f"colour resized {plan.color.size[0]}×{plan.color.size[1]} → depth's "
                         f"{plan.target_size[0]}×{plan.target_size[1]} (K scaled)")
    return {
        "depth_units": units,
        "camera_convention": "ROS optical frame (x right, y down, z forward) = the Scan's OpenCV camera",
        "color_resolution": list(plan.color.size) if plan.color.size else None,
        "depth_resolution": list(plan.depth.size) if plan.depth.size else None,
        "converted": converted,
    }
