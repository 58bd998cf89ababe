"""ROS 2 (CDR) and Foxglove (protobuf) MCAP logs → `Scan` (loader "mcap").

One pass over the file(s) builds a small index: per image topic the header stamp and the position of
every message (never its bytes), the camera calibrations (deduplicated), the TF tree and any pose
topics. Pixels are read lazily: `read_pixels` seeks to the one chunk holding the message.

Choices, in the order they are made:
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
  counted. Transforms on a `*tf_static` topic hold at all times, and so does a Foxglove transform sent
  only once (Foxglove keeps a transform until it is replaced). Without TF, a PoseStamped/Odometry topic
  (`pose_topic`; used by itself when it is the only one) gives the pose of the camera rig's root frame
  (Odometry: of its child_frame_id), composed with any static TF down to the camera. Without either, or
  when `lidar_topic` is given, a sensor_msgs/PointCloud2 LiDAR topic whose frame TF connects to the
  camera gives the poses: KISS-ICP LiDAR odometry, interpolated at the colour stamps and composed with
  the LiDAR → camera transform (`loaders.mcap.lidar`, odometry in `loaders.kiss_icp`); the poses are then in the
  first LiDAR scan's frame.
* damage — a truncated file is read up to the cut, chunks failing their CRC are skipped; both are
  reported in one warning line and in `scan.metadata["damage"]`.
* pixels — colour RGB at the depth image's resolution (K scaled accordingly), undistorted with the
  calibration (plumb_bob, rational_polynomial, equidistant) into the projection matrix P's camera;
  `*rect*` topics use P and no distortion.

Modules: `index` (one pass over the log → `LogIndex`, cached), `messages` (single messages by position),
`decode` (message fields, image encodings), `undistort` (lens undistortion, depth registration),
`pointcloud` (PointCloud2), `topics` (the topic plan: which messages make which frame, and their poses),
`lidar` (the log's LiDAR as a `kiss_icp.LidarSource`), `reader` (`open_mcap`, pixels on demand),
`describe` (`describe_mcap`, for `inspect`).
"""
