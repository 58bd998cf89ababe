"""Query answers: the heatmap layer of the shared scene mesh, upright labelled hit boxes, ranking and scores."""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from recorders.colors import colormap, palette, rgba32
from recorders.rerun import paths as P
from recorders.rerun.scene import boxes3d, layer
from recorders.rerun.tables import heatmap_legend, markdown, ranking_table, vertex_scores
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Mesh

MAX_HITS = 5  # boxes shown
MAX_LABELS = 3  # of them labelled
TOP_SCORES = 20


def log_query(
    rec: rr.RecordingStream, result: Any, mesh: Mesh, hierarchy: Hierarchy, rotation: np.ndarray
) -> None:
    """One query at the current time (fixed paths: each query replaces the previous answer): heatmap colours, hit boxes and vertices, ranking, scores, text."""
    scores = vertex_scores(result, hierarchy)
    lo, hi = heatmap_range(scores)
    rec.log(P.SCENE, layer(P.HEATMAP_LAYER, rgba32(colormap(scores, lo, hi))))
    rec.log(P.QUERY_LEGEND, markdown(heatmap_legend(result, scores, lo, hi)))
    _log_hits(rec, result.hits[:MAX_HITS], mesh, hierarchy, rotation)
    rec.log(P.QUERY_RANKING, markdown(ranking_table(result)))
    level = result.segment_scores if result.target == "segment" else result.object_scores
    if level is not None and len(level):
        top = np.sort(np.asarray(level, dtype=np.float64))[::-1][:TOP_SCORES]
        rec.log(P.QUERY_SCORES, rr.BarChart(top))
    rec.log(P.QUERY_TEXT, rr.TextDocument(result.query, media_type=rr.MediaType.TEXT))


def heatmap_range(scores: np.ndarray) -> tuple[float | None, float | None]:
    """Colour range of the heatmap: the median vertex score (dark) to the best (yellow), so the answer
    stands out instead of the bulk of middling scores."""
    finite = scores[np.isfinite(scores)]
    if not finite.size:
        return None, None
    lo, hi = float(np.median(finite)), float(finite.max())
    return (lo, hi) if hi > lo else (None, None)


def _log_hits(
    rec: rr.RecordingStream, hits: list, mesh: Mesh, hierarchy: Hierarchy, rotation: np.ndarray
) -> None:
    """Boxes upright in the gravity frame, labelled 'label · score', and the hits' vertices."""
    bright = palette(max(len(hits), 1))
    hit_ids = np.full(mesh.num_vertices, -1, np.int64)
    points, point_colors = [], []
    for rank, hit in reversed(list(enumerate(hits))):  # the best hit wins shared vertices
        ids = hierarchy.segment_ids if hit.kind == "segment" else hierarchy.object_ids
        hit_ids[ids == hit.id] = rank
    for rank in range(len(hits)):
        verts = mesh.vertices[hit_ids == rank]
        if len(verts):
            points.append(verts)
            point_colors.append(np.tile(bright[rank], (len(verts), 1)))
    if not points:
        rec.log(P.QUERY_RESULTS, rr.Clear(recursive=False))
        rec.log(P.QUERY_VERTICES, rr.Clear(recursive=False))
        return
    ranks = np.unique(hit_ids[hit_ids >= 0])
    _, boxes = boxes3d(
        mesh.vertices,
        hit_ids,
        rotation,
        labels=[f"#{r + 1} {hits[r].label}" if r < MAX_LABELS else "" for r in ranks],
        colors=bright[ranks],
        radii=0.008,
        show_labels=True,
    )
    rec.log(P.QUERY_RESULTS, boxes)
    rec.log(
        P.QUERY_VERTICES,
        rr.Points3D(np.concatenate(points), colors=rgba32(np.concatenate(point_colors)), radii=0.006),
    )
