"""The frames and mounts of the simulated robot the MCAP writer publishes: map → odom → base_link →
camera_link → camera_color_optical_frame, and a LiDAR on base_link."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# --- ROS 2 message definitions (rosbag2 "ros2msg" concatenation) -------------------------------


# --- the TF tree a robot would publish ---------------------------------------------------------

WORLD, ODOM, BASE, CAMERA_LINK, OPTICAL = (
    "map",
    "odom",
    "base_link",
    "camera_link",
    "camera_color_optical_frame",
)


def _rigid(rotvec, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation
    return T


# camera mounted 1.1 m up, 5 cm forward, pitched down 10°; optical axes from the link's x-forward axes
BASE_TO_CAMERA_LINK = _rigid([0.0, np.deg2rad(10.0), 0.0], [0.05, 0.02, 1.1])
CAMERA_LINK_TO_OPTICAL = np.eye(4)
CAMERA_LINK_TO_OPTICAL[:3, :3] = Rotation.from_euler("xyz", [-np.pi / 2, 0.0, -np.pi / 2]).as_matrix()
OPTICAL_TO_BASE = np.linalg.inv(BASE_TO_CAMERA_LINK @ CAMERA_LINK_TO_OPTICAL)


def map_to_odom(t_s: float, drift: bool) -> np.ndarray:
    """A slow localisation drift: 1 cm/s and 0.1°/s."""
    if not drift:
        return np.eye(4)
    return _rigid([0.0, 0.0, np.deg2rad(0.1) * t_s], [0.01 * t_s, -0.005 * t_s, 0.0])


def camera_tf_edges(
    cam_to_world: np.ndarray, t_s: float, drift: bool = True
) -> list[tuple[str, str, np.ndarray]]:
    """Dynamic (parent, child, T) edges whose composition with the static mount is `cam_to_world`."""
    T_map_odom = map_to_odom(t_s, drift)
    T_odom_base = np.linalg.inv(T_map_odom) @ cam_to_world @ OPTICAL_TO_BASE
    return [(WORLD, ODOM, T_map_odom), (ODOM, BASE, T_odom_base)]


STATIC_EDGES = [(BASE, CAMERA_LINK, BASE_TO_CAMERA_LINK), (CAMERA_LINK, OPTICAL, CAMERA_LINK_TO_OPTICAL)]


LIDAR, LIDAR_TOPIC = "lidar_link", "/lidar/points"
# LiDAR on a mast 1.3 m up, 5 cm behind the camera, turned 90° (its x axis to the robot's left)
BASE_TO_LIDAR = _rigid([0.0, 0.0, np.pi / 2], [-0.05, 0.0, 1.3])


def lidar_to_world(cam_to_world: np.ndarray) -> np.ndarray:
    """The LiDAR's pose for a camera pose: both hang rigidly off base_link."""
    return cam_to_world @ OPTICAL_TO_BASE @ BASE_TO_LIDAR
