"""LiDAR sweeps of a robot log as a `LidarSource` for KISS-ICP (`loaders.kiss_icp`): the PointCloud2
messages of one topic and the LiDAR → camera mount from the log's TF."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from loaders.kiss_icp import LIDAR_SETTINGS, ODOMETRY_FRAME, KissIcpSettings, Sweep, lidar_poses
from loaders.robotlog.index import LogIndex, TopicInfo
from loaders.robotlog.pointcloud import pointcloud2_points
from loaders.robotlog.topics import make_plan, pick_lidar_topic
from search3d_rec.scan import Scan


@dataclass
class LogLidar:
    """One PointCloud2 topic of a log, read lazily, and its mount on the camera frame `camera`."""

    index: LogIndex
    topic: TopicInfo
    camera: str

    @property
    def name(self) -> str:
        return self.topic.topic

    @property
    def frame_id(self) -> str:
        return self.topic.frame_id

    @property
    def count(self) -> int:
        return len(self.topic.refs)

    def sweeps(self, bad: Counter) -> Iterator[Sweep]:
        """(stamp, points, per-point times) of each message; unreadable ones counted in `bad`."""
        reader = self.index.messages(self.index)
        try:
            for ref in self.topic.refs:
                try:
                    points, times = pointcloud2_points(reader.decode(ref))
                except Exception as err:  # a malformed cloud: count it, keep going
                    bad[f"unreadable PointCloud2 ({err})"] += 1
                    continue
                yield ref.stamp, points, times
        finally:
            reader.close()

    def lidar_to_camera(self, stamp: int) -> np.ndarray:
        lidar = self.frame_id or ODOMETRY_FRAME + "_lidar"
        return np.eye(4) if lidar == self.camera else self.index.tf.lookup(lidar, self.camera, stamp)


def lidar_source(index: LogIndex, scan: Scan | None = None, lidar_topic: str | None = None) -> LogLidar:
    """The log's LiDAR (`lidar_topic`, or its PointCloud2 topic with the most scans) mounted on the camera
    of `scan` (or the camera the loader would choose); InputError when the log has no usable LiDAR."""
    camera = (scan.metadata.get("camera_frame") if scan else None) or make_plan(index, {}).color.frame_id
    return LogLidar(index, pick_lidar_topic(index, lidar_topic, camera), camera)


def scan_lidar(scan: Scan) -> LogLidar | None:
    """The LiDAR of a scan opened from a robot log with a PointCloud2 topic, else None (what
    `estimate_poses(scan, lidar=...)` takes to pose such a scan from its LiDAR)."""
    index = getattr(getattr(scan, "_read_pixels", None), "index", None)
    if not isinstance(index, LogIndex) or not scan.metadata.get("lidar_topics"):
        return None
    return lidar_source(index, scan, scan.metadata.get("lidar_topic"))


def lidar_poses_for_index(
    index: LogIndex,
    scan: Scan,
    lidar_topic: str | None = None,
    settings: KissIcpSettings | None = None,
    initial_pose: np.ndarray | None = None,
) -> Scan:
    """`scan` (opened from the log of `index`) with camera poses from KISS-ICP LiDAR odometry on its
    PointCloud2 topic (`lidar_topic`, or the log's LiDAR topic): in the first LiDAR scan's frame, or
    left-multiplied by `initial_pose`. Frames outside the LiDAR's time range are skipped and counted."""
    return lidar_poses(scan, lidar_source(index, scan, lidar_topic), settings or LIDAR_SETTINGS, initial_pose)
