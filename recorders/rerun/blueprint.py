"""The default viewer layout: one tab per question a user asks of a run.

| tab | shows | timeline to scrub |
|---|---|---|
| objects | object colours (structure dimmed), upright labelled boxes, trajectory and camera frustum | (static) |
| segments & merging | segment colours of the merge state, the merged pair (orange = kept, cyan = merged in) and its labelled centroid line; the merge log beside it | `merge_step` |
| features | PCA-RGB of the object features and of the segment features (before / after merging) | `merge_step` |
| query | the current query's heatmap and its top hits as labelled boxes; ranking and scores | `query` |
| camera | RGB with the 2D segments at half opacity and the crop boxes; depth; the crop mosaic | `frame`, `object` |
| ground truth | ground-truth object and part classes (when the input has them) | (static) |
| summary | the input, stage timings and counts, visible-pixel tables | `stage` |

The 3D views share one mesh (`/world/scene`) and differ only in which colour layer feeds
`Mesh3D:vertex_colors` (a blueprint component mapping). They open from above at an oblique angle computed
from the scene's bounds in the gravity frame (`scene.scene_frame`). Rerun 0.41's time panel is one for all
tabs, so the layout opens it on `merge_step` (the merging tab's timeline; the objects and features tabs
read static data or data on it too); pick `query` or `frame` in the time panel for those tabs.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb
from rerun.blueprint.encodings import VisualizerComponentMapping

from recorders.rerun import paths as P
from recorders.rerun.scene import SceneFrame

TABS = ("objects", "segments & merging", "features", "query", "camera", "ground truth", "summary")
CAMERA_3D = ["+ /world/trajectory", "+ /world/camera", "+ /world/camera/image"]


def colour_layer(layer: str) -> rr.blueprint.Visualizer:
    """The scene mesh's visualizer with `Mesh3D:vertex_colors` read from another colour layer."""
    if layer == P.INPUT_COLORS:
        return rr.Mesh3D.from_fields().visualizer()
    mapping = VisualizerComponentMapping(
        "Mesh3D:vertex_colors", "SourceComponent", source_component=P.layer_component(layer)
    )
    return rr.Mesh3D.from_fields().visualizer(mappings=[mapping])


def scene_view(name: str, layer: str, extra: list[str], frame: SceneFrame | None) -> rrb.Spatial3DView:
    """A 3D view of the shared scene mesh in one colour layer, plus `extra` entities, framed on the scene."""
    eye = None
    if frame is not None:
        eye = rrb.EyeControls3D(
            kind=rrb.Eye3DKind.Orbital,
            position=frame.eye.tolist(),
            look_target=frame.target.tolist(),
            eye_up=[0.0, 0.0, 1.0],
        )
    return rrb.Spatial3DView(
        name=name,
        origin=P.ROOT,
        contents=[f"+ {P.SCENE}", *extra],
        overrides={P.SCENE: colour_layer(layer)},
        eye_controls=eye,
        line_grid=rrb.LineGrid3D(visible=False),
    )


def objects_tab(frame: SceneFrame | None) -> rrb.Horizontal:
    """Objects in their colours with labelled boxes, the cameras, and the input's description."""
    return rrb.Horizontal(
        scene_view("objects", P.OBJECTS_LAYER, [f"+ {P.OBJECT_BOXES}", *CAMERA_3D], frame),
        rrb.TextDocumentView(name="input", origin=P.INPUT),
        column_shares=[4, 1],
        name="objects",
    )


def query_tab(frame: SceneFrame | None) -> rrb.Horizontal:
    """The current query's heatmap and hit boxes beside its ranking, scores and heatmap legend."""
    return rrb.Horizontal(
        scene_view("query", P.HEATMAP_LAYER, [f"+ {P.QUERY_RESULTS}"], frame),
        rrb.Vertical(
            rrb.TextDocumentView(name="ranking", origin=P.QUERY_RANKING),
            rrb.BarChartView(name="scores", origin=P.QUERY_SCORES),
            rrb.TextDocumentView(name="heatmap legend", origin=P.QUERY_LEGEND),
            row_shares=[3, 2, 1],
        ),
        column_shares=[3, 2],
        name="query",
    )


def live_query_blueprint(frame: SceneFrame | None = None) -> rrb.Blueprint:
    """The layout of a live question-and-answer session: the query tab first, then the objects and the
    segments; the time panel on `query`, following the newest answer (scrub back through earlier ones)."""
    segments = scene_view("segments", P.SEGMENTS_LAYER, [], frame)
    return rrb.Blueprint(
        rrb.Tabs(query_tab(frame), objects_tab(frame), segments, active_tab=0),
        rrb.TimePanel(timeline=P.QUERY, state="collapsed", play_state="following"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def default_blueprint(frame: SceneFrame | None = None, *, ground_truth: bool = False) -> rrb.Blueprint:
    """The layout sent with the recording (the viewer's default; users can still rearrange it)."""
    objects = objects_tab(frame)
    merging = rrb.Horizontal(
        scene_view("merge state", P.SEGMENTS_LAYER, [f"+ {P.MERGE_LINES}/**"], frame),
        rrb.TextLogView(name="merge log", origin=P.MERGE_LOG),
        column_shares=[3, 2],
        name="segments & merging",
    )
    features = rrb.Horizontal(
        scene_view("object features", P.OBJECT_FEATURES_LAYER, [], frame),
        scene_view("segment features", P.SEGMENT_FEATURES_LAYER, [], frame),
        name="features",
    )
    query = query_tab(frame)
    camera = rrb.Horizontal(
        rrb.Spatial2DView(
            name="camera",
            origin=P.IMAGE,
            contents=[f"+ {P.RGB}", f"+ {P.SEGMENTS_2D}", f"+ {P.CROP_BOXES}"],
            overrides={P.SEGMENTS_2D: rr.SegmentationImage.from_fields(opacity=0.5)},
        ),
        rrb.Vertical(
            rrb.Spatial2DView(name="depth", origin=P.IMAGE, contents=[f"+ {P.DEPTH}"]),
            rrb.Spatial2DView(name="crops", origin=P.CROPS),
        ),
        column_shares=[3, 2],
        name="camera",
    )
    tabs = [objects, merging, features, query, camera]
    if ground_truth:
        tabs.append(
            rrb.Horizontal(
                scene_view("ground-truth objects", P.GT_OBJECTS_LAYER, [], frame),
                scene_view("ground-truth parts", P.GT_PARTS_LAYER, [], frame),
                name="ground truth",
            )
        )
    tabs.append(
        rrb.Horizontal(
            rrb.TextDocumentView(name="summary", origin=P.SUMMARY),
            rrb.Vertical(
                rrb.TextDocumentView(name="top views", origin=P.VIEW_TABLE),
                rrb.TensorView(name="visible pixels", origin=P.VIEW_COUNTS),
            ),
            name="summary",
        )
    )
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=0),
        rrb.TimePanel(timeline=P.MERGE_STEP, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
