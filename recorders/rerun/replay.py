"""Annotation contexts built as Arrow arrays, and the replay of semantic merges as per-step contexts.

Merges are replayed without per-vertex data: the per-vertex pre-merge ids are logged once, and each merge
step re-logs only an AnnotationContext (S entries) in which every pre-merge id takes the colour and label of
the segment it now belongs to; Rerun resolves class colours through it, so scrubbing `merge_step`
recolours the mesh.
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
    """Which merged segment each pre-merge segment belongs to, as merges arrive (S-sized, no per-vertex work).

    `base` holds the per-vertex class ids (logged once); `context()` maps every original id to its current
    root's palette colour and a 'segment a (← b, c) · object o' label.
    """

    MAX_LISTED = 8

    def __init__(self, segment_ids: np.ndarray, segment_object: np.ndarray | None) -> None:
        ids = np.asarray(segment_ids)
        self.base = class_ids(ids)
        n = int(ids.max()) + 1 if ids.size and ids.max() >= 0 else 0
        if segment_object is not None:
            n = max(n, len(segment_object))
        self.root = np.arange(n)
        self.members: dict[int, list[int]] = {}  # root → its merged-in ids (only roots with merges)
        self.objects = np.full(n, -1, np.int64)
        if segment_object is not None:
            self.objects[: len(segment_object)] = np.asarray(segment_object)
        self.colors = rgba32(palette(n))
        self.labels = [self._label(s) for s in range(n)]
        self.steps = 0

    def _grow(self, n: int) -> None:
        old = len(self.root)
        if n <= old:
            return
        self.root = np.concatenate([self.root, np.arange(old, n)])
        self.objects = np.concatenate([self.objects, np.full(n - old, -1, np.int64)])
        self.colors = rgba32(palette(n))
        self.labels += [self._label(s) for s in range(old, n)]

    def _merged(self, r: int) -> str:
        """' ← b, c' for a root with merged-in segments, else ''."""
        merged = self.members.get(r)
        if not merged:
            return ""
        more = f", … +{len(merged) - self.MAX_LISTED}" if len(merged) > self.MAX_LISTED else ""
        return " ← " + ", ".join(map(str, merged[: self.MAX_LISTED])) + more

    def _label(self, r: int) -> str:
        merged = self._merged(r)
        text = f"segment {r}" + (f" ({merged[1:]})" if merged else "")
        return text + (f" · object {self.objects[r]}" if self.objects[r] >= 0 else "")

    def merge(self, a: int, b: int, object_id: int = -1) -> None:
        """Segment b (and all merged into it) joins a's merged segment."""
        self._grow(max(a, b) + 1)
        ra, rb = int(self.root[a]), int(self.root[b])
        self.steps += 1
        if ra == rb:
            return
        moved = [rb, *self.members.pop(rb, [])]
        self.members[ra] = sorted(self.members.get(ra, []) + moved)
        self.root[moved] = ra
        if self.objects[ra] < 0:
            self.objects[ra] = object_id
        label = self._label(ra)
        for s in [ra, *self.members[ra]]:
            self.labels[s] = label

    def context(
        self, old_to_new: np.ndarray | None = None, new_object: np.ndarray | None = None
    ) -> rr.AnnotationContext:
        """Original id → its root's colour and label; with `old_to_new`, 'segment new (was a ← b, c)'."""
        labels = self.labels
        if old_to_new is not None:
            names: dict[int, str] = {}
            labels = []
            for s, r in enumerate(self.root.tolist()):
                new = int(old_to_new[s])
                if new < 0:
                    labels.append(self.labels[s])
                    continue
                if r not in names:
                    obj = int(new_object[new]) if new_object is not None and new < len(new_object) else -1
                    names[r] = f"segment {new} (was {r}{self._merged(r)})" + (
                        f" · object {obj}" if obj >= 0 else ""
                    )
                labels.append(names[r])
        return id_context(labels, self.colors[self.root])

    def renumbering(self, segment_ids: np.ndarray) -> np.ndarray | None:
        """old id → new id when per-vertex `segment_ids` group vertices exactly like the current roots, else None.

        Ids without vertices map to -1.
        """
        new = np.asarray(segment_ids)
        if new.shape != self.base.shape:
            return None
        keep = self.base != NONE_ID
        if not np.array_equal(new < 0, ~keep):
            return None
        old = self.base[keep].astype(np.int64)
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
