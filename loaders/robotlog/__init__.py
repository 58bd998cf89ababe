"""Robot logs (MCAP, rosbag2, ROS 1 bags) → `Scan`: the code every container shares, written once.

A container package (`loaders.mcap`, `loaders.rosbag`) walks its own records and hands each message to
`index.index_message`; from the resulting `LogIndex` on, everything is common: `topics` (which image,
calibration, pose and LiDAR topics make the frames, colour/depth pairing, TF poses), `decode` (image
encodings, compressedDepth PNG/RVL, message fields of ROS 1, ROS 2 and Foxglove messages), `undistort`
(lens undistortion, depth registration), `pointcloud` (PointCloud2), `lidar` (the log's LiDAR for
KISS-ICP), `reader` (`open_log`: the lazily read Scan, pixels on demand), `describe` (`inspect`'s view).
"""
