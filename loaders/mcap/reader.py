"""The lazy frame reader: `open_mcap` (loader "mcap") and the pixels of a frame on demand."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from loaders.kiss_icp import ODOMETRY_FRAME, lidar_camera_poses
from loaders.mcap.decode import (
    CameraModel,
    decode_image,
)
from loaders.mcap.index import LogIndex, MsgRef, TopicInfo, detect, index_for, report_damage
from loaders.mcap.lidar import McapLidar
from loaders.mcap.messages import MessageReader
from loaders.mcap.topics import Plan, lidar_topics, make_plan, output_K
from loaders.mcap.undistort import register_depth, remap, resize_to, undistort_maps
from loaders.spec import LoaderSpec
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


# --- reading pixels ----------------------------------------------------------------------------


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
    infos, skipped = lidar_camera_poses(McapLidar(index, plan.lidar, plan.color.frame_id), plan.infos)
    plan.frames = {k: plan.frames[info.index] for k, info in enumerate(infos)}
    plan.infos = [replace(info, index=k) for k, info in enumerate(infos)]
    plan.skipped.update(skipped)
    plan.world = ODOMETRY_FRAME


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


LOADERS = (
    LoaderSpec(
        "mcap",
        detect,
        open_mcap,
        "a ROS 2 / Foxglove .mcap log or a rosbag2 folder (metadata.yaml + *.mcap)",
        10,
    ),
)
