"""The default viewer layout of a search3d-rec recording.

Left: the 3D scene (`/world`) and, in a second tab, the current query's answer (`/queries`).
Right: the camera (RGB with the 2D segments over it at half opacity) and tabs for the crops, the views,
the merge log, the query ranking and scores, and the run summary. The time panel opens on `frame`.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

from recorders.rerun import paths as P

# Entities that overlap the scene mesh; they start hidden in the scene view (toggle them in the viewer).
HIDDEN_IN_SCENE = (
    P.GT_OBJECTS,
    P.GT_PARTS,
    P.SEGMENTS,
    P.SEGMENTS_MERGED,
    P.OBJECT_FEATURES,
    P.SEGMENT_FEATURES,
    P.OBJECTS,
)


def default_blueprint() -> rrb.Blueprint:
    """The layout sent with every sink (the viewer's default; users can still rearrange it)."""
    hidden = {path: rrb.EntityBehavior(visible=False) for path in HIDDEN_IN_SCENE}
    hidden[P.OBJECT_BOXES] = rrb.EntityBehavior(visible=True)  # visibility is inherited
    scene = rrb.Spatial3DView(name="scene", origin=P.WORLD, overrides=hidden)
    query3d = rrb.Spatial3DView(name="query", origin=P.QUERIES)
    camera = rrb.Spatial2DView(
        name="camera",
        origin=P.IMAGE,
        overrides={P.SEGMENTS_2D: rr.SegmentationImage.from_fields(opacity=0.5)},
    )
    queries = rrb.Vertical(
        rrb.TextDocumentView(name="ranking", origin=P.QUERIES, contents="/queries/*/ranking"),
        rrb.BarChartView(name="scores", origin=P.QUERIES, contents="/queries/*/scores"),
        name="queries",
    )
    views = rrb.Vertical(
        rrb.TextDocumentView(name="top views", origin=P.VIEW_TABLE),
        rrb.TensorView(name="visible pixels", origin=P.VIEW_COUNTS),
        name="views",
    )
    tabs = rrb.Tabs(
        rrb.Spatial2DView(name="crops", origin=P.CROPS),
        rrb.TextLogView(name="merges", origin=P.MERGE_LOG),
        queries,
        views,
        rrb.TextDocumentView(name="summary", origin=P.SUMMARY),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Tabs(scene, query3d),
            rrb.Vertical(camera, tabs, row_shares=[1, 1]),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=P.FRAME),
        collapse_panels=False,
    )
