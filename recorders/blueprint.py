"""The default viewer layout of a search3d-rec recording.

Left: the 3D scene (`/world`) and, in a second tab, the current query's answer (`/queries`).
Right: the camera (RGB with the 2D segments over it at half opacity) and tabs for the crops, the views,
the merge log, the query ranking and scores, and the run summary. The time panel opens on `frame`.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

# Entities that overlap the scene mesh; they start hidden in the scene view (toggle them in the viewer).
HIDDEN_IN_SCENE = (
    "/world/gt/objects",
    "/world/gt/parts",
    "/world/segments",
    "/world/segments_merged",
    "/world/features/objects",
    "/world/features/segments",
    "/world/objects",
)


def default_blueprint() -> rrb.Blueprint:
    """The layout sent with every sink (the viewer's default; users can still rearrange it)."""
    hidden = {path: rrb.EntityBehavior(visible=False) for path in HIDDEN_IN_SCENE}
    hidden["/world/objects/boxes"] = rrb.EntityBehavior(visible=True)  # visibility is inherited
    scene = rrb.Spatial3DView(name="scene", origin="/world", overrides=hidden)
    query3d = rrb.Spatial3DView(name="query", origin="/queries")
    camera = rrb.Spatial2DView(
        name="camera",
        origin="/world/camera/image",
        overrides={"/world/camera/image/segments_2d": rr.SegmentationImage.from_fields(opacity=0.5)},
    )
    queries = rrb.Vertical(
        rrb.TextDocumentView(name="ranking", origin="/queries", contents="/queries/*/ranking"),
        rrb.BarChartView(name="scores", origin="/queries", contents="/queries/*/scores"),
        name="queries",
    )
    views = rrb.Vertical(
        rrb.TextDocumentView(name="top views", origin="/pipeline/views/table"),
        rrb.TensorView(name="visible pixels", origin="/pipeline/views/counts"),
        name="views",
    )
    tabs = rrb.Tabs(
        rrb.Spatial2DView(name="crops", origin="/pipeline/crops"),
        rrb.TextLogView(name="merges", origin="/pipeline/merges"),
        queries,
        views,
        rrb.TextDocumentView(name="summary", origin="/pipeline/summary"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Tabs(scene, query3d),
            rrb.Vertical(camera, tabs, row_shares=[1, 1]),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame"),
        collapse_panels=False,
    )
