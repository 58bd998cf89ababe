"""Writers: any `Scan` → a scan folder (`scan_folder.export_scan_folder`) or a ROS 2 / Foxglove MCAP log
(`mcap.export_mcap`), with the pieces the MCAP writer is built from: ROS 2 messages (`ros2_messages`),
image and depth codecs (`codecs`), the simulated robot's frames (`rig`) and a simulated LiDAR
(`lidar_sim`). The only part of `loaders/` that writes files."""
