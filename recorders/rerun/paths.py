"""Entity paths, component names and timelines of a search3d-rec recording (shared with the blueprint).

Timelines
---------
| timeline      | kind      | set by                                                              |
|---------------|-----------|---------------------------------------------------------------------|
| `frame`       | sequence  | input frame index (frames, 2D segments, crop boxes)                |
| `sensor_time` | timestamp | the frame's timestamp (ns), next to `frame`                        |
| `stage`       | sequence  | pipeline step 1 geometry … 6 search (summary, statistics)           |
| `merge_step`  | sequence  | one step per semantic merge (−1 = before merging)                   |
| `query`       | sequence  | query index                                                         |
| `object`      | sequence  | object id, for flipping through the crop mosaics                   |

Each event sets exactly its own timelines (the time context is reset first: `set_time` is sticky). What does
not change over a timeline is static (objects, object features, ground truth), so it shows on every one.

Gravity: `/world` carries one static Transform3D that rotates the input's world frame so that the estimated
`up` becomes +Z (identity for Z-up inputs); every 3D entity lives under `/world` and keeps the input's
coordinates, so mesh, boxes, heatmaps, camera frustum and trajectory agree. The 3D views have origin `/`.

Shared geometry: `/world/scene` holds the scene mesh's positions, triangles and normals once (static);
every coloured layer is one more `vertex_colors` component on that entity (`<Layer>:vertex_colors`,
logged with `rr.DynamicArchetype`), and each 3D view maps `Mesh3D:vertex_colors` to its layer with a
blueprint component mapping. The ceiling and the walls between the default eye and the room are not in
`/world/scene`'s triangles; they are `/world/structure_hidden` (not in the default views).

Entities
--------
| entity                                  | archetype                                         | timeline |
|-----------------------------------------|---------------------------------------------------|----------|
| `/`                                     | ViewCoordinates (Z up)                            | static |
| `/world`                                | Transform3D: input frame → gravity-aligned (up = +Z) | static |
| `/world/scene`                          | Mesh3D geometry + input colours (`Mesh3D:vertex_colors`) | static |
| `/world/scene` `Objects:vertex_colors`  | object colours, structure dimmed                  | static |
| `/world/scene` `ObjectFeatures:vertex_colors` | PCA-RGB of the object features              | static |
| `/world/scene` `Segments:vertex_colors` | segment colours (dimmed) of the merge state       | merge_step (−1, every `merge_every`-th, last) |
| `/world/scene` `SegmentFeatures:vertex_colors` | PCA-RGB of segment features, before / after merging | merge_step (−1 / last) |
| `/world/scene` `Heatmap:vertex_colors`  | the current query's scores (viridis; unscored grey) | query |
| `/world/scene` `GtObjects:vertex_colors`, `GtParts:vertex_colors` | ground-truth classes   | static |
| `/world/structure_hidden`               | Mesh3D: ceiling and eye-side walls                | static |
| `/world/input_mesh`                     | Mesh3D: the input mesh, when the method ran on another one | static |
| `/world/objects/boxes`                  | Boxes3D, gravity-upright, "object k · label"      | static |
| `/world/merges`                         | LineStrips3D centroid a–b of all merges so far    | merge_step |
| `/world/merges/current`                 | LineStrips3D of this merge, labelled with its log line | merge_step |
| `/world/merges/pair`                    | Points3D of the two merged segments (two bright colours) + Boxes3D | merge_step |
| `/world/trajectory`                     | LineStrips3D of camera centres                    | static |
| `/world/camera`                         | Transform3D (+ static TransformAxes3D)            | frame |
| `/world/camera/image`                   | Pinhole                                           | frame |
| `/world/camera/image/rgb`, `/depth`     | EncodedImage (JPEG), EncodedDepthImage (PNG, mm)  | frame |
| `/world/camera/image/segments_2d`       | SegmentationImage (+ AnnotationContext)           | frame |
| `/world/camera/image/crops`             | Boxes2D of the crops taken from this frame        | frame |
| `/world/queries/results`                | Boxes3D of the top hits, upright, labelled "#rank label · score" | query |
| `/world/queries/results_vertices`       | Points3D of the top hits' vertices                | query |
| `/world/queries/ranking`, `scores`, `text`, `heatmap` | ranking table, BarChart, query text, heatmap legend | query |
| `/pipeline/input`                       | TextDocument about the scan (and gravity)         | static |
| `/pipeline/views/counts`, `visible`, `table` | Tensor, BarChart, TextDocument of visible pixels | stage |
| `/pipeline/crops`, `/pipeline/crops/info` | crop mosaic per object, tile table              | object |
| `/pipeline/merges`                      | TextLog, one line per merge                       | merge_step |
| `/pipeline/summary`, `/pipeline/stats/<name>` | TextDocument, Scalars                       | stage; summary static at close |
"""

from __future__ import annotations

# Timelines
FRAME = "frame"
SENSOR_TIME = "sensor_time"
STAGE = "stage"
MERGE_STEP = "merge_step"
QUERY = "query"
OBJECT = "object"

# 3D world (all under one gravity transform)
ROOT = "/"
WORLD = "/world"
SCENE = "/world/scene"
STRUCTURE_HIDDEN = "/world/structure_hidden"
INPUT_MESH = "/world/input_mesh"
TRAJECTORY = "/world/trajectory"
CAMERA = "/world/camera"
IMAGE = "/world/camera/image"
RGB = "/world/camera/image/rgb"
DEPTH = "/world/camera/image/depth"
SEGMENTS_2D = "/world/camera/image/segments_2d"
CROP_BOXES = "/world/camera/image/crops"
OBJECT_BOXES = "/world/objects/boxes"
MERGE_LINES = "/world/merges"
MERGE_CURRENT = "/world/merges/current"
MERGE_PAIR = "/world/merges/pair"
QUERIES = "/world/queries"
QUERY_RESULTS = "/world/queries/results"
QUERY_VERTICES = "/world/queries/results_vertices"
QUERY_RANKING = "/world/queries/ranking"
QUERY_SCORES = "/world/queries/scores"
QUERY_TEXT = "/world/queries/text"
QUERY_LEGEND = "/world/queries/heatmap"

# Colour layers on SCENE: DynamicArchetype name → `<name>:vertex_colors`
INPUT_COLORS = "Mesh3D:vertex_colors"
OBJECTS_LAYER = "Objects"
OBJECT_FEATURES_LAYER = "ObjectFeatures"
SEGMENTS_LAYER = "Segments"
SEGMENT_FEATURES_LAYER = "SegmentFeatures"
HEATMAP_LAYER = "Heatmap"
GT_OBJECTS_LAYER = "GtObjects"
GT_PARTS_LAYER = "GtParts"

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


def layer_component(layer: str) -> str:
    """The column a colour layer is stored in on SCENE, e.g. 'Objects:vertex_colors'."""
    return layer if ":" in layer else f"{layer}:vertex_colors"
