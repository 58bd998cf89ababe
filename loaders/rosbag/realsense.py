"""RealSense recordings (the RealSense Viewer's / librealsense's `.bag`) in the robot log's vocabulary.

librealsense writes one stream per `/device_<d>/sensor_<s>/<Stream>_<i>/` prefix: `image/data`
(sensor_msgs/Image; depth `mono16` in the sensor's depth units, no frame id), `info/camera_info`
(K and D from its intrinsics, the distortion named by librealsense — "Brown Conrady", "Inverse Brown
Conrady", …; no P) and `tf/<group>` (geometry_msgs/Transform: the extrinsics from its extrinsics group's
reference stream to it, p_stream = R·p_ref + t, as `device::get_extrinsics` returns them), and each
sensor's options on
`/device_<d>/sensor_<s>/option/<name>/value` (std_msgs/Float32; "Depth Units" in metres per unit).
Here each stream becomes a TF frame (`device_0/sensor_1/Color_0`) whose static edge to its group's
reference is the extrinsic, so that unaligned depth is registered into colour like any ROS camera pair;
depth topics get their sensor's depth units; distortion names become ROS model names.
"""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np

from loaders.robotlog.index import LogIndex
from loaders.tf_tree import make_transform

STREAM = re.compile(r"^/(device_\d+)/(sensor_\d+)/([A-Za-z]+_\d+)/")
EXTRINSIC = re.compile(r"^/(device_\d+)/(sensor_\d+)/([A-Za-z]+_\d+)/tf/(?:ref_)?(\d+)$")
DEPTH_UNITS = re.compile(r"^/(device_\d+)/(sensor_\d+)/option/Depth[ _]Units/value$")
DISTORTION = {  # librealsense's rs2_distortion names → ROS distortion models
    "None": "plumb_bob",
    "Brown Conrady": "plumb_bob",
    "Modified Brown Conrady": "plumb_bob",
    "Inverse Brown Conrady": "inverse_brown_conrady",
    "Kannala Brandt4": "equidistant",
    "FTheta": "ftheta",
}


def wanted(topic: str, type_name: str) -> bool:
    """Messages the RealSense conversion needs besides the images and calibrations."""
    return bool(EXTRINSIC.match(topic) or DEPTH_UNITS.match(topic))


def collect(index: LogIndex, topic: str, msg) -> None:
    """Keep an extrinsic or a depth-units value (they are few and small)."""
    store = index.extra.setdefault("realsense", {"extrinsics": {}, "depth_units": {}})
    m = EXTRINSIC.match(topic)
    if m:
        t, q = msg.translation, msg.rotation
        store["extrinsics"][(m.group(1), m.group(2), m.group(3))] = (
            m.group(4),
            np.array([t.x, t.y, t.z], dtype=np.float64),
            np.array([q.x, q.y, q.z, q.w], dtype=np.float64),
        )
        return
    m = DEPTH_UNITS.match(topic)
    if m:
        store["depth_units"][(m.group(1), m.group(2))] = float(msg.data)


def is_realsense(index: LogIndex) -> bool:
    return any(STREAM.match(t) and t.endswith("/image/data") for t in index.topics)


def apply_realsense(index: LogIndex) -> None:
    """Frame ids, extrinsics as static TF, depth units and distortion names for a RealSense layout."""
    if not is_realsense(index):
        return
    store = index.extra.get("realsense", {"extrinsics": {}, "depth_units": {}})
    converted = ["RealSense layout: streams named as TF frames (device_N/sensor_N/Stream_N)"]
    for topic, info in index.topics.items():
        m = STREAM.match(topic)
        if not m:
            continue
        frame = "/".join(m.groups())
        if topic.endswith("/image/data") and not info.frame_id:
            info.frame_id = frame
        units = store["depth_units"].get((m.group(1), m.group(2)))
        if info.role == "depth" and units and units > 0 and "32FC1" not in info.encoding:
            info.depth_scale = units / 0.001
            if abs(units - 0.001) > 1e-12:
                converted.append(f"{topic}: depth units {units:g} m (×{info.depth_scale:g} on millimetres)")
        if topic in index.camera_infos:
            index.camera_infos[topic] = [
                (stamp, replace(model, frame_id=model.frame_id or frame, model=DISTORTION.get(model.model, model.model)))
                for stamp, model in index.camera_infos[topic]
            ]
    for (device, sensor, stream), (group, t, q) in sorted(store["extrinsics"].items()):
        # librealsense records reference → stream (p_stream = R p_ref + t); TF wants the stream's pose in
        # the reference (T_ref_stream), so each stream hangs below its group's reference frame
        T_ref_stream = np.linalg.inv(make_transform(t, q))
        index.tf.add_matrix(f"{device}/extrinsics_{group}", f"{device}/{sensor}/{stream}", 0, T_ref_stream, static=True)
    if store["extrinsics"]:
        converted.append("stream extrinsics (tf/N) as static TF edges to their group's reference")
    index.conversions += converted
