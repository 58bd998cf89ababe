"""`open_mcap` (loader "mcap"): an MCAP log or a rosbag2 folder with MCAP storage → `Scan`, through the
shared robot-log layer (`loaders.robotlog.reader`)."""

from __future__ import annotations

from loaders.mcap.index import detect, index_for
from loaders.robotlog.reader import check_options, open_log
from loaders.spec import LoaderSpec
from search3d_rec.scan import Scan


def open_mcap(path: str, **options) -> Scan:
    """Open an MCAP log as a Scan; options: rgb_topic, depth_topic, camera_info_topic, depth_info_topic,
    world_frame, pose_topic, sync_tolerance (s), lidar_topic."""
    check_options("mcap", options)
    return open_log(index_for(path), path, options, "mcap")


LOADERS = (
    LoaderSpec(
        "mcap",
        detect,
        open_mcap,
        "a ROS 2 / Foxglove .mcap log or a rosbag2 folder (metadata.yaml + *.mcap)",
        10,
    ),
)
