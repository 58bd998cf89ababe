"""Annotation contexts built as Arrow arrays (2D segment images), and the replay of semantic merges.

Rerun 0.41 colours a Mesh3D by its vertex colours only (per-vertex class ids do not resolve through an
annotation context on meshes), so the merge replay produces per-vertex colours of the merge state; the
recorder logs them every `merge_every`-th merge and highlights each merged pair separately.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import rerun as rr

from recorders.colors import GREY, palette, rgba32

NONE_ID = 65535  # class id of vertices without an object/segment


def class_ids(ids: np.ndarray) -> np.ndarray:
    """Per-vertex ids (-1 = none) as Rerun class ids (uint16, NONE_ID = none)."""
    ids = np.asarray(ids)
    return np.where((ids < 0) | (ids >= NONE_ID), NONE_ID, ids).astype(np.uint16)


_CONTEXT_TYPE = rr.components.AnnotationContextBatch._ARROW_DATATYPE


def id_context(
    labels: Sequence[str], colors: np.ndarray, ids: np.ndarray | None = None, *, none: bool = True
) -> rr.AnnotationContext:
    """AnnotationContext of ids (default 0..n-1) → labels and packed RGBA colours, built as one Arrow
    array (a Python ClassDescription per id costs ~50 µs); `none` adds NONE_ID → grey 'none'."""
    ids = np.arange(len(labels), dtype=np.uint16) if ids is None else np.asarray(ids, dtype=np.uint16)
    colors = np.asarray(colors, dtype=np.uint32)
    labels = list(labels)
    if none:
        ids = np.append(ids, np.uint16(NONE_ID))
        colors = np.append(colors, rgba32(GREY[None])[0])
        labels.append("none")
    entry = _CONTEXT_TYPE.value_type
    desc = entry.field("class_description").type
    info = pa.StructArray.from_arrays(
        [pa.array(ids, pa.uint16()), pa.array(labels, pa.string()), pa.array(colors, pa.uint32())],
        fields=list(desc.field("info").type),
    )
    n = len(ids)
    empty = pa.array(np.zeros(n + 1, np.int32))

    def no_keypoints(name: str) -> pa.Array:
        t = desc.field(name).type
        return pa.ListArray.from_arrays(empty, pa.array([], t.value_type), type=t)

    described = pa.StructArray.from_arrays(
        [info, no_keypoints("keypoint_annotations"), no_keypoints("keypoint_connections")],
        fields=list(desc),
    )
    entries = pa.StructArray.from_arrays([pa.array(ids, pa.uint16()), described], fields=list(entry))
    return rr.AnnotationContext(
        pa.ListArray.from_arrays(pa.array([0, n], pa.int32()), entries, type=_CONTEXT_TYPE)
    )


class MergeReplay:
    """Which merged segment each pre-merge segment belongs to, as merges arrive (S-sized bookkeeping).

    `base` holds the per-vertex pre-merge ids; `vertex_colors()` paints every vertex with its current
    merged segment's palette colour (dimmed), and the two segments of the latest merge in two bright colours.
    """

    def __init__(self, segment_ids: np.ndarray, segment_object: np.ndarray | None) -> None:
        ids = np.asarray(segment_ids)
        self.base = np.where(ids < 0, -1, ids).astype(np.int64)
        n = int(ids.max()) + 1 if ids.size and ids.max() >= 0 else 0
        if segment_object is not None:
            n = max(n, len(segment_object))
        self.root = np.arange(n)
        self.objects = np.full(n, -1, np.int64)
        if segment_object is not None:
            self.objects[: len(segment_object)] = np.asarray(segment_object)
        self.steps = 0
        self.last: tuple[np.ndarray, np.ndarray] | None = None  # pre-merge ids on each side of the last merge
        ok = np.flatnonzero(self.base >= 0)  # vertices grouped by pre-merge id, for `vertices_of`
        self._by_segment = ok[np.argsort(self.base[ok], kind="stable")]
        self._sorted_ids = self.base[self._by_segment]

    def _grow(self, n: int) -> None:
        old = len(self.root)
        if n > old:
            self.root = np.concatenate([self.root, np.arange(old, n)])
            self.objects = np.concatenate([self.objects, np.full(n - old, -1, np.int64)])

    def merge(self, a: int, b: int, object_id: int = -1) -> None:
        """Segment b (and all merged into it) joins a's merged segment."""
        self._grow(max(a, b) + 1)
        ra, rb = int(self.root[a]), int(self.root[b])
        self.steps += 1
        side_a = np.flatnonzero(self.root == ra)
        side_b = np.flatnonzero(self.root == rb) if rb != ra else np.zeros(0, np.int64)
        self.last = (side_a, side_b)
        if ra == rb:
            return
        self.root[side_b] = ra
        if self.objects[ra] < 0:
            self.objects[ra] = object_id

    def vertices_of(self, side: np.ndarray) -> np.ndarray:
        """Ascending indices of the vertices whose pre-merge id is in `side` (= `flatnonzero(isin(base,
        side))`, without a pass over every vertex: the recorder asks this twice per merge)."""
        side = np.asarray(side, np.int64)
        if not len(side):
            return np.zeros(0, np.int64)
        lo = np.searchsorted(self._sorted_ids, side, "left")
        hi = np.searchsorted(self._sorted_ids, side, "right")
        return np.sort(np.concatenate([self._by_segment[a:b] for a, b in zip(lo, hi, strict=True)]))

    def vertex_roots(self) -> np.ndarray:
        """Per-vertex merged segment id (the root), −1 where no segment."""
        out = np.full(self.base.shape, -1, np.int64)
        ok = self.base >= 0
        out[ok] = self.root[self.base[ok]]
        return out

    def vertex_colors(self, highlight: bool = True, dimmed: bool = True, keep: float = 0.2) -> np.ndarray:
        """(N, 3) uint8: merged segments in (dimmed) palette colours; with `highlight` the last merge's two
        sides bright."""
        table = palette(max(len(self.root), 1))
        colors = dim_palette(table, keep) if dimmed else table
        out = np.tile(dim_palette(GREY[None], keep), (len(self.base), 1))
        roots = self.vertex_roots()
        ok = roots >= 0
        out[ok] = colors[roots[ok]]
        if highlight and self.last is not None:
            for side, color in zip(self.last, HIGHLIGHT, strict=True):
                out[self.vertices_of(side)] = color
        return out

    def renumbering(self, segment_ids: np.ndarray) -> np.ndarray | None:
        """old id → new id when per-vertex `segment_ids` group vertices exactly like the current roots, else None.

        Ids without vertices map to -1.
        """
        new = np.asarray(segment_ids)
        if new.shape != self.base.shape:
            return None
        keep = self.base >= 0
        if not np.array_equal(new < 0, ~keep):
            return None
        old = self.base[keep]
        new = new[keep].astype(np.int64)
        old_to_new = np.full(len(self.root), -1, np.int64)
        old_to_new[old] = new  # one of the values per old id; checked next
        if not np.array_equal(old_to_new[old], new):
            return None
        root_to_new = np.full(len(self.root), -1, np.int64)
        present = old_to_new >= 0
        root_to_new[self.root[present]] = old_to_new[present]
        if not np.array_equal(root_to_new[self.root[present]], old_to_new[present]):
            return None  # two vertices of one merged segment got different new ids
        if len(np.unique(old_to_new[present])) != len(np.unique(self.root[present])):
            return None  # two merged segments share a new id
        return old_to_new


HIGHLIGHT = np.array([[255, 140, 0], [0, 220, 255]], np.uint8)  # side a (kept), side b (merged in)


def dim_palette(colors: np.ndarray, keep: float) -> np.ndarray:
    """Colours faded towards a dark grey, so a highlight stands out."""
    grey = np.array([70, 70, 76], np.float64)
    return (keep * np.asarray(colors, np.float64) + (1 - keep) * grey).clip(0, 255).astype(np.uint8)
