"""ROS 2 (CDR) and Foxglove (protobuf) MCAP logs → `Scan` (loader "mcap").

The MCAP container only: one pass over the file's records (chunks decompressed and CRC-checked, a cut-off
file read up to the cut, chunks failing their CRC skipped; both reported in one warning line and in
`scan.metadata["damage"]`) feeds every message to the shared robot-log index (`loaders.robotlog`), which
chooses topics, pairs colour and depth, looks up TF poses and decodes pixels for every container alike.
Pixels are read lazily: a message is found again by its record offset and slot in the chunk.

Modules: `index` (one pass over the log → `LogIndex`, cached), `messages` (single messages by position),
`decoders` (ROS 2 CDR and protobuf decoders), `reader` (`open_mcap`), `describe` (`describe_mcap`, for
`inspect`), `lidar` (LiDAR odometry poses for a log given by path).
"""
