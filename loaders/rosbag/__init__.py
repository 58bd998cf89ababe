"""ROS bags read with `rosbags` (no ROS install) → `Scan`: rosbag2 with sqlite3 storage (loader "rosbag2":
a `.db3` file or a rosbag2 folder) and ROS 1 bags (loader "rosbag1": `.bag`, RealSense Viewer recordings
included).

Only the containers live here: `source` walks a bag's messages once into the shared robot-log index
(`loaders.robotlog`, the same topic choice, TF, CameraInfo, decoding and time synchronisation as MCAP)
and reads single messages back by position; `recover` re-indexes a ROS 1 bag whose index is missing or
cut off; `realsense` maps librealsense's topic layout (streams, extrinsics, depth units) onto TF frames;
`reader` has the loaders and their content-based detection.
"""
