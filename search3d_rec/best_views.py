"""The best view of every object and segment: the input frame (index and sensor time) that shows it most.

An object's best view is the first of its top-K views (step ④: most distinct visible pixels). A segment's
best view is, among its parent object's top-K views, the one where the segment shows the most distinct
pixels under the same object visibility test; a segment hidden in all of them takes its parent's best
view. Only those (few) frames are read again, so the pass costs a handful of projections.

These are what a search over many recordings reports: "the wooden chair is in log X at 12:03:41.2".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the scene file imports this module; reading a scene should not load the numba kernels
    from search3d_rec.hierarchy import Hierarchy
    from search3d_rec.object_features.views import ObjectViews
    from search3d_rec.scan import Scan

NO_VIEW = -1


@dataclass
class BestViews:
    """Per object (M,) and per segment (S,): the input frame index and its timestamp (ns); -1 = none."""

    object_frame: np.ndarray  # (M,) int64
    object_time: np.ndarray  # (M,) int64
    segment_frame: np.ndarray  # (S,) int64
    segment_time: np.ndarray  # (S,) int64

    def arrays(self) -> dict[str, np.ndarray]:
        """The scene-file arrays (names as stored)."""
        return {
            "object_view_frame": self.object_frame,
            "object_view_time": self.object_time,
            "segment_view_frame": self.segment_frame,
            "segment_view_time": self.segment_time,
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> BestViews | None:
        if "object_view_frame" not in arrays:
            return None
        return cls(*(np.asarray(arrays[k], np.int64) for k in cls.empty(0, 0).arrays()))

    @classmethod
    def empty(cls, num_objects: int, num_segments: int) -> BestViews:
        m = np.full(num_objects, NO_VIEW, np.int64)
        s = np.full(num_segments, NO_VIEW, np.int64)
        return cls(m, m.copy(), s, s.copy())


def best_views(scan: Scan, hierarchy: Hierarchy, views: ObjectViews, depth_tol: float = 0.2) -> BestViews:
    """Best views of the objects (from `views`) and of the segments of `hierarchy` (see module doc)."""
    from search3d_rec.object_features.views import frame_object_pixels, read_posed_frames

    if scan.mesh is None:
        raise ValueError("best views need the scan's mesh")
    M, S = hierarchy.num_objects, hierarchy.num_segments
    index = np.asarray([info.index for info in scan.infos], np.int64)
    stamp = np.asarray([info.timestamp for info in scan.infos], np.int64)
    obj_pos = np.asarray([int(v[0]) if len(v) else NO_VIEW for v in views.top_views], np.int64)

    seg_pos = np.full(S, NO_VIEW, np.int64)
    seg_best = np.zeros(S, np.int64)
    candidates = sorted({int(p) for v in views.top_views for p in v})
    if S and candidates:
        ids = np.asarray(hierarchy.segment_ids)
        keep = np.flatnonzero(ids >= 0)
        verts, seg_ids = scan.mesh.vertices[keep], ids[keep].astype(np.int64)
        owners: dict[int, list[int]] = {}
        for o, v in enumerate(views.top_views):
            for p in v:
                owners.setdefault(int(p), []).append(o)
        parent = np.asarray(hierarchy.segment_object)
        for pos, frame in read_posed_frames(
            scan, np.asarray(candidates, np.int64)
        ):  # ascending: ties → earlier
            counts, _ = frame_object_pixels(frame, verts, seg_ids, S, depth_tol)
            better = np.isin(parent, owners[pos]) & (counts > seg_best)
            seg_best[better] = counts[better]
            seg_pos[better] = pos
    unseen = seg_pos == NO_VIEW
    if S and M:
        seg_pos[unseen] = obj_pos[np.asarray(hierarchy.segment_object)[unseen]]

    def frames(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ok = pos >= 0
        return np.where(ok, index[np.clip(pos, 0, None)], NO_VIEW), np.where(
            ok, stamp[np.clip(pos, 0, None)], NO_VIEW
        )

    if not len(index):
        return BestViews.empty(M, S)
    return BestViews(*frames(obj_pos), *frames(seg_pos))
