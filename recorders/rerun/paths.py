"""Entity paths and timelines of a search3d-rec recording, shared by the recorder and the blueprint.

Timelines
---------
| timeline      | kind      | set by                                                        |
|---------------|-----------|---------------------------------------------------------------|
| `frame`       | sequence  | input frame index (frames, 2D segments, crop boxes)          |
| `sensor_time` | timestamp | the frame's timestamp (ns), next to `frame`                  |
| `stage`       | sequence  | pipeline step 1 geometry … 6 search                           |
| `merge_step`  | sequence  | one step per semantic merge (−1 = before merging)             |
| `query`       | sequence  | query index                                                   |
| `object`      | sequence  | object id, for flipping through the crop mosaics             |

Each event sets exactly its own timelines (the time context is reset first, because `set_time` is sticky),
so query results never carry a stale `frame` value.

Entities
--------
| entity                               | archetype                        | when                       |
|--------------------------------------|----------------------------------|----------------------------|
| `/world`                             | ViewCoordinates (Z up), AnnotationContext of objects | static |
| `/world/mesh`                        | Mesh3D, vertex colours           | static (on_scan / on_geometry) |
| `/world/geometry`                    | Mesh3D                           | static, only when the method's mesh differs from the input mesh |
| `/world/gt/objects`, `/world/gt/parts` | Mesh3D class_ids + AnnotationContext of GT class names | static |
| `/world/trajectory`                  | LineStrips3D of camera centres   | static                     |
| `/world/camera`                      | Transform3D (+ static TransformAxes3D) | frame                |
| `/world/camera/image`                | Pinhole (all fields each frame)  | frame                      |
| `/world/camera/image/rgb`            | EncodedImage (JPEG)              | frame                      |
| `/world/camera/image/depth`          | EncodedDepthImage (PNG, mm) or DepthImage | frame             |
| `/world/camera/image/segments_2d`    | SegmentationImage (+ own AnnotationContext) | frame, stage 5  |
| `/world/camera/image/crops`          | Boxes2D of the crops taken from this frame  | frame           |
| `/world/objects`                     | Mesh3D class_ids = object id     | stage 2                    |
| `/world/objects/boxes`               | Boxes3D (axis-aligned), labels   | stage 2                    |
| `/world/segments`                    | Mesh3D class_ids = pre-merge segment id, logged once | stage 3 + merge_step −1 |
| `/world/segments`                    | AnnotationContext: pre-merge id → merged segment's colour, label | stage 3 + merge_step −1; stage 5 + each merge_step (every `merge_every`-th, and the last); stage 5 alone: renumbered labels |
| `/world/segments_merged`             | Mesh3D class_ids + AnnotationContext | stage 5, only if the merged result does not coarsen `/world/segments` |
| `/world/merges`                      | LineStrips3D centroid a–b, all merges so far | stage 5, merge_step |
| `/world/features/objects`            | Mesh3D, PCA-RGB vertex colours   | stage 4                    |
| `/world/features/segments`           | Mesh3D, PCA-RGB vertex colours   | stage 5 + merge_step −1 (before merging) / last step (after) |
| `/pipeline/input`                    | TextDocument about the scan      | static                     |
| `/pipeline/views/counts`             | Tensor (F_used, M) visible pixels | stage 4                   |
| `/pipeline/views/visible`            | BarChart: visible pixels per object | stage 4                 |
| `/pipeline/views/table`              | TextDocument: each object's top views | stage 4               |
| `/pipeline/crops`                    | EncodedImage: one mosaic of ≤ 15 crops per object | stage 4, object |
| `/pipeline/crops/info`               | TextDocument: tile → frame, level, box | stage 4, object      |
| `/pipeline/merges`                   | TextLog, one line per merge      | stage 5, merge_step        |
| `/pipeline/summary`                  | TextDocument: stage timings, counts, recorder cost | stage; static at close |
| `/pipeline/stats/<name>`             | Scalars (stage seconds, numeric counts) | stage              |
| `/queries`                           | ViewCoordinates (Z up)           | static                     |
| `/queries/heatmap`                   | Mesh3D coloured by the current query's scores (viridis; unscored grey) | query |
| `/queries/<n>/heatmap`               | TextDocument: level and score range of the heatmap | query      |
| `/queries/<n>/results`               | Boxes3D of the top hits, `hit.label` | query                  |
| `/queries/<n>/results_vertices`      | Points3D of the top hits' vertices | query                    |
| `/queries/<n>/ranking`               | TextDocument (markdown table)    | query                      |
| `/queries/<n>/scores`                | BarChart of the top scores       | query                      |
| `/queries/<n>/text`                  | TextDocument: the query string   | query                      |
"""

from __future__ import annotations

# Timelines
FRAME = "frame"
SENSOR_TIME = "sensor_time"
STAGE = "stage"
MERGE_STEP = "merge_step"
QUERY = "query"
OBJECT = "object"

# 3D world
WORLD = "/world"
MESH = "/world/mesh"
GEOMETRY = "/world/geometry"
GT = "/world/gt"
GT_OBJECTS = "/world/gt/objects"
GT_PARTS = "/world/gt/parts"
TRAJECTORY = "/world/trajectory"
CAMERA = "/world/camera"
IMAGE = "/world/camera/image"
RGB = "/world/camera/image/rgb"
DEPTH = "/world/camera/image/depth"
SEGMENTS_2D = "/world/camera/image/segments_2d"
CROP_BOXES = "/world/camera/image/crops"
OBJECTS = "/world/objects"
OBJECT_BOXES = "/world/objects/boxes"
SEGMENTS = "/world/segments"
SEGMENTS_MERGED = "/world/segments_merged"
MERGE_LINES = "/world/merges"
FEATURES = "/world/features"
OBJECT_FEATURES = "/world/features/objects"
SEGMENT_FEATURES = "/world/features/segments"

# Pipeline documents, tables and statistics
INPUT = "/pipeline/input"
VIEW_COUNTS = "/pipeline/views/counts"
VIEW_VISIBLE = "/pipeline/views/visible"
VIEW_TABLE = "/pipeline/views/table"
CROPS = "/pipeline/crops"
CROPS_INFO = "/pipeline/crops/info"
MERGE_LOG = "/pipeline/merges"
SUMMARY = "/pipeline/summary"
STATS = "/pipeline/stats"

# Queries: /queries/heatmap is shared, /queries/<n>/... belongs to query n
QUERIES = "/queries"
HEATMAP = "/queries/heatmap"


def query_path(index: int, leaf: str = "") -> str:
    """`/queries/<index>` or `/queries/<index>/<leaf>` (heatmap, results, results_vertices, ranking, scores, text)."""
    return f"{QUERIES}/{index}" + (f"/{leaf}" if leaf else "")
