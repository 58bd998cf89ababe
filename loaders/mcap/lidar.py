"""KISS-ICP LiDAR poses for a scan opened from an MCAP log (the log's PointCloud2 topic)."""

from __future__ import annotations

import numpy as np

from loaders.kiss_icp import KissIcpSettings
from loaders.mcap.index import index_for
from loaders.robotlog.lidar import lidar_poses_for_index
from search3d_rec.scan import Scan


def lidar_poses_for_scan(
    mcap_path: str,
    scan: Scan,
    lidar_topic: str | None = None,
    settings: KissIcpSettings | None = None,
    initial_pose: np.ndarray | None = None,
) -> Scan:
    """`scan` (opened from the MCAP log at `mcap_path`) posed by LiDAR odometry on its PointCloud2 topic
    (see `loaders.robotlog.lidar.lidar_poses_for_index`)."""
    return lidar_poses_for_index(index_for(mcap_path), scan, lidar_topic, settings, initial_pose)
