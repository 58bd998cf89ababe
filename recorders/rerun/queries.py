"""Query answers: the heatmap layer of the shared scene mesh, upright labelled hit boxes, ranking and scores."""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from recorders.colors import colormap, palette, rgba32
from recorders.rerun import paths as P
from recorders.rerun.scene import boxes3d, layer
from recorders.rerun.tables import heatmap_legend, markdown, ranking_table
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Mesh

MAX_HITS = 5  # boxes shown
MAX_LABELS = 3  # of them labelled
TOP_SCORES = 20


def log_query(
    rec: rr.RecordingStream,
    result: Any,
    mesh: Mesh,
    hierarchy: Hierarchy,
    rotation: np.ndarray,
    levels: dict | None = None,
) -> None:
    """One query at the current time (fixed paths: each query replaces the previous answer): heatmap colours, hit boxes and vertices, ranking, scores, text.

    Colours and the heatmap's range are computed per object / segment and then looked up per vertex, so an
    answer costs a few passes over the vertices however many there are (the same colours as colouring
    every vertex's score). `levels`: a dict that keeps `vertex_index` per level between the answers of one
    fixed hierarchy (a session's)."""
    level, ids = _target_level(result, hierarchy)
    key = (result.target, len(level))
    if levels is not None and key in levels:
        index, counts = levels[key]
    else:
        index, counts = vertex_index(ids, len(level))
        if levels is not None:
            levels[key] = index, counts
    lo, hi = heatmap_range_of(level, counts)
    shown = level[counts > 0]
    c_lo, c_hi = (lo, hi) if lo is not None else (_min_max(shown) if shown.size else (None, None))
    table = rgba32(colormap(np.concatenate([[np.nan], level]), c_lo, c_hi))
    rec.log(P.SCENE, layer(P.HEATMAP_LAYER, table[index]))
    rec.log(P.QUERY_LEGEND, markdown(heatmap_legend(result, shown, lo, hi)))
    _log_hits(rec, result.hits[:MAX_HITS], mesh, index, rotation)
    rec.log(P.QUERY_RANKING, markdown(ranking_table(result)))
    scores = result.segment_scores if result.target == "segment" else result.object_scores
    if scores is not None and len(scores):
        top = np.sort(np.asarray(scores, dtype=np.float64))[::-1][:TOP_SCORES]
        rec.log(P.QUERY_SCORES, rr.BarChart(top))
    rec.log(P.QUERY_TEXT, rr.TextDocument(result.query, media_type=rr.MediaType.TEXT))


def _target_level(result: Any, hierarchy: Hierarchy) -> tuple[np.ndarray, np.ndarray]:
    """(scores of the query's target level as float64, the per-vertex ids of that level)."""
    if result.target == "segment" and result.segment_scores is not None:
        return np.asarray(result.segment_scores, np.float64), np.asarray(hierarchy.segment_ids)
    return np.asarray(result.object_scores, np.float64), np.asarray(hierarchy.object_ids)


def vertex_index(ids: np.ndarray, items: int) -> tuple[np.ndarray, np.ndarray]:
    """(per vertex: its item's id + 1, or 0 when it has none; the vertices of each item, (items,))."""
    index = np.where((ids >= 0) & (ids < items), ids + 1, 0)
    return index, np.bincount(index, minlength=items + 1)[1:]


def _min_max(values: np.ndarray) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    return (float(finite.min()), float(finite.max())) if finite.size else (None, None)


def heatmap_range(scores: np.ndarray) -> tuple[float | None, float | None]:
    """Colour range of the heatmap: the median vertex score (dark) to the best (yellow), so the answer
    stands out instead of the bulk of middling scores."""
    finite = scores[np.isfinite(scores)]
    if not finite.size:
        return None, None
    lo, hi = float(np.median(finite)), float(finite.max())
    return (lo, hi) if hi > lo else (None, None)


def heatmap_range_of(level: np.ndarray, counts: np.ndarray) -> tuple[float | None, float | None]:
    """`heatmap_range` of the per-vertex scores, from the item scores and their vertex counts: the median
    of `counts[k]` copies of `level[k]` (the mean of the two middle values for an even count)."""
    ok = np.isfinite(level) & (counts > 0)
    values, weights = level[ok], counts[ok]
    if not values.size:
        return None, None
    order = np.argsort(values, kind="stable")
    values, ends = values[order], np.cumsum(weights[order])
    n = int(ends[-1])
    a, b = values[np.searchsorted(ends, (n - 1) // 2, side="right")], values[np.searchsorted(ends, n // 2, side="right")]
    lo, hi = float(np.mean([a, b])), float(values[-1])
    return (lo, hi) if hi > lo else (None, None)


def _log_hits(rec: rr.RecordingStream, hits: list, mesh: Mesh, index: np.ndarray, rotation: np.ndarray) -> None:
    """Boxes upright in the gravity frame, labelled 'label · score', and the hits' vertices. `index`: per
    vertex its item's id + 1 at the hits' level (0: none; see `vertex_index`)."""
    bright = palette(max(len(hits), 1))
    none = len(hits)
    rank_of = np.full(int(index.max(initial=0)) + 1, none, np.int64)  # item id + 1 → rank of its hit
    for rank, hit in reversed(list(enumerate(hits))):  # the best hit wins an item hit twice
        if hit.id + 1 < len(rank_of):
            rank_of[hit.id + 1] = rank
    rank_of[0] = none
    hit_ids = rank_of[index]
    chosen = np.flatnonzero(hit_ids < none)
    if not len(chosen):
        rec.log(P.QUERY_RESULTS, rr.Clear(recursive=False))
        rec.log(P.QUERY_VERTICES, rr.Clear(recursive=False))
        return
    order = chosen[np.argsort(hit_ids[chosen], kind="stable")]  # by rank, then by vertex
    point_ranks, points = hit_ids[order], mesh.vertices[order]
    ranks = np.flatnonzero(np.bincount(point_ranks, minlength=none))
    _, boxes = boxes3d(
        points,
        point_ranks,
        rotation,
        labels=[f"#{r + 1} {hits[r].label}" if r < MAX_LABELS else "" for r in ranks],
        colors=bright[ranks],
        radii=0.008,
        show_labels=True,
    )
    rec.log(P.QUERY_RESULTS, boxes)
    rec.log(P.QUERY_VERTICES, rr.Points3D(points, colors=rgba32(bright[point_ranks]), radii=0.006))
