"""The Rerun recorder, split by responsibility.

- `recorder`: RerunRecorder, the per-stage logging (implements `search3d_rec.recorder.Recorder`)
- `paths`: entity paths and timelines, shared with `blueprint` (the default viewer layout)
- `sinks`: file sink under a temporary name, loopback gRPC server, spawned viewer
- `replay`: annotation contexts and the merge replay (per-step contexts instead of per-vertex data)
- `encoding`: JPEG / PNG-depth images, crop mosaics, mesh normals and per-id boxes
- `tables`: markdown tables, legends and merge log lines
"""

from recorders.rerun.encoding import crop_mosaic, encode_depth_png, encode_jpeg, id_boxes, vertex_normals
from recorders.rerun.recorder import RerunRecorder
from recorders.rerun.replay import NONE_ID, MergeReplay, class_ids, id_context
from recorders.rerun.sinks import viewer_command
from recorders.rerun.tables import merge_text

__all__ = [
    "NONE_ID",
    "MergeReplay",
    "RerunRecorder",
    "class_ids",
    "crop_mosaic",
    "encode_depth_png",
    "encode_jpeg",
    "id_boxes",
    "id_context",
    "merge_text",
    "vertex_normals",
    "viewer_command",
]
