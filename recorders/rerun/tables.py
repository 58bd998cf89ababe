"""The recording's text: markdown tables (views, crops, query ranking), legends and merge log lines."""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from recorders.rerun.encoding import MAX_MOSAIC
from search3d_rec.hierarchy import Hierarchy

MAX_TABLE_ROWS = 300


def markdown(text: str) -> rr.TextDocument:
    """A TextDocument rendered as markdown (the default media type is plain text)."""
    return rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN)


def vertex_scores(result: Any, hierarchy: Hierarchy) -> np.ndarray:
    """Per-vertex score of the query's target level (NaN where a vertex has no object/segment)."""
    if result.target == "segment" and result.segment_scores is not None:
        level, ids = np.asarray(result.segment_scores), hierarchy.segment_ids
    else:
        level, ids = np.asarray(result.object_scores), hierarchy.object_ids
    out = np.full(ids.shape[0], np.nan)
    ok = (ids >= 0) & (ids < len(level))
    out[ok] = level[ids[ok]]
    return out


def heatmap_legend(result: Any, scores: np.ndarray, lo: float | None = None, hi: float | None = None) -> str:
    """Markdown: what the query tab's heatmap shows for this query (level and the viridis score range)."""
    finite = scores[np.isfinite(scores)]
    if not finite.size:
        return f"**{md(result.query)}**: no scores (grey)"
    lo = finite.min() if lo is None else lo
    hi = finite.max() if hi is None else hi
    return (
        f"**{md(result.query)}**: {result.target} scores, viridis {lo:.3f} (dark, and below) → {hi:.3f} (yellow);"
        f" all scores {finite.min():.3f} … {finite.max():.3f}; grey = unscored"
    )


def merge_text(step: int, r: Any) -> str:
    """'merge 12: object 3 · seg 41 ← seg 44 · d=0.031 m · cos=0.27 · 180+95 verts'."""
    return (
        f"merge {step}: object {r.object_id} · seg {r.a} ← seg {r.b} · d={r.distance:.3f} m"
        f" · cos={r.cosine:.2f} · {r.size_a}+{r.size_b} verts"
    )


def ranking_table(result: Any) -> str:
    """Markdown: the query, then rank / kind / id / object / score / label of each hit."""
    lines = [
        f"### {md(result.query)}",
        "",
        "| rank | kind | id | object | score | label |",
        "|---|---|---|---|---|---|",
    ]
    for h in result.hits:
        lines.append(f"| {h.rank} | {h.kind} | {h.id} | {h.object_id} | {h.score:.3f} | {md(h.label)} |")
    return "\n".join(lines)


def views_table(frame_indices: np.ndarray, counts: np.ndarray, top_views: list[np.ndarray]) -> str:
    """Markdown: each object's visible pixels and its chosen views (frame: pixels)."""
    lines = ["| object | visible px | top views (frame: px) |", "|---|---|---|"]
    col = {int(f): i for i, f in enumerate(frame_indices)}
    for k, views in enumerate(top_views[:MAX_TABLE_ROWS]):
        total = int(counts[:, k].sum()) if counts.ndim == 2 and k < counts.shape[1] else 0
        parts = []
        for f in np.asarray(views).tolist():
            px = int(counts[col[f], k]) if f in col and k < counts.shape[1] else 0
            parts.append(f"{f}: {px}")
        lines.append(f"| {k} | {total} | {', '.join(parts)} |")
    if len(top_views) > MAX_TABLE_ROWS:
        lines.append(f"\n… {len(top_views) - MAX_TABLE_ROWS} more objects")
    return "\n".join(lines)


def crops_table(object_id: int, boxes: np.ndarray) -> str:
    """Markdown: the tiles of one object's mosaic."""
    lines = [
        f"### object {object_id}",
        "",
        "| tile | frame | level | x1 | y1 | x2 | y2 |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, (f, level, x1, y1, x2, y2) in enumerate(boxes[:MAX_MOSAIC].tolist()):
        lines.append(f"| {i} | {int(f)} | {int(level)} | {x1:.0f} | {y1:.0f} | {x2:.0f} | {y2:.0f} |")
    return "\n".join(lines)


def object_name(k: int, labels: list[str] | None) -> str:
    """'object k · label' (or 'object k')."""
    if labels is not None and k < len(labels) and labels[k]:
        return f"object {k} · {labels[k]}"
    return f"object {k}"


def md(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return str(text).replace("|", "\\|").replace("\n", " ")
