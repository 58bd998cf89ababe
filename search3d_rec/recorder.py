"""The recorder protocol: the pipeline calls `on_<event>(...)` with plain arrays and core dataclasses.

The `recorders` package implements it with rerun; the core never imports rerun. A library user who wants
no recording passes `NullRecorder()`.
Every method is optional to act on; the null recorder ignores everything.

Stages (the `stage` timeline): 1 geometry, 2 objects, 3 segments, 4 object features, 5 segment features
and merging, 6 search.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from search3d_rec.gravity import Gravity
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Frame, Mesh, Scan


@runtime_checkable
class Recorder(Protocol):
    """What the pipeline reports to: one `on_<event>` call per intermediate (see the module docstring)."""

    def on_scan(self, scan: Scan) -> None:
        """Input: given mesh (static), ground truth (static, AnnotationContext), camera trajectory."""

    def on_frame(self, frame: Frame) -> None:
        """One input frame: RGB (JPEG), depth, Pinhole and camera pose on `frame` and `sensor_time`.

        Called once per frame index, in any order; a recorder may subsample (RerunRecorder's `frame_every`).
        """

    def on_geometry(self, mesh: Mesh, source: str, gravity: Gravity | None = None) -> None:
        """Stage 1: the scene mesh the method runs on ("given" or "tsdf") and, when known, its gravity
        (`search3d_rec.gravity.Gravity`: up in the input frame, how it was found, the structure planes)."""

    def on_objects(self, mesh: Mesh, object_ids: np.ndarray, labels: list[str] | None = None) -> None:
        """Stage 2: per-vertex object ids (-1 none) → one entity with class ids + labelled boxes."""

    def on_segments(self, mesh: Mesh, hierarchy: Hierarchy, name: str = "segments") -> None:
        """Stage 3: per-vertex segment ids (one entity, `/world/<name>` in Rerun).

        `name` tells segmentations apart: "segments" before semantic merging (the state that merge steps
        start from), e.g. "segments_merged" for the renumbered result after it.
        """

    def on_views(
        self, frame_indices: np.ndarray, pixel_counts: np.ndarray, top_views: list[np.ndarray]
    ) -> None:
        """Stage 4: visible-pixel counts (F_used, M) and each object's chosen frame indices."""

    def on_object_crops(self, object_id: int, crops: list[np.ndarray], boxes: np.ndarray) -> None:
        """Stage 4: the crops that fed one object's feature; boxes rows (frame_index, level, x1, y1, x2, y2)."""

    def on_segments2d(self, frame: Frame, label_map: np.ndarray) -> None:
        """Stage 5: the 2D segment label map (H, W) int32 of a sampled frame (0 = none, 1.. = regions)."""

    def on_features(self, mesh: Mesh, hierarchy: Hierarchy, kind: str) -> None:
        """Stages 4/5: PCA-RGB of object ("objects") or segment ("segments") features on the mesh."""

    def on_merge(self, step: int, record: Any, mesh: Mesh, segment_ids: np.ndarray) -> None:
        """Stage 5: one semantic merge (a MergeRecord) and the per-vertex segment ids after it.

        `step` counts merges from 0; `segment_ids` (N,) keep the numbering of `on_segments("segments")`.
        """

    def on_query(self, index: int, result: Any, mesh: Mesh, hierarchy: Hierarchy) -> None:
        """Stage 6: one query's result (a QueryResult) as annotated entities on the `query` timeline.

        `index` counts the queries of one recording from 0.
        """

    def on_stage(self, stage: int, name: str, seconds: float, counts: dict[str, Any]) -> None:
        """A pipeline stage finished (timings and counts for the summary document)."""

    def on_note(self, text: str) -> None:
        """A caveat about the whole run (e.g. scores that are not meaningful), shown in the summary."""

    def close(self) -> None:
        """Flush and finalise outputs."""


class NullRecorder:
    """Records nothing (library use, and the 'without recorder' benchmark)."""

    def __getattr__(self, name: str):
        if name.startswith("on_") or name == "close":
            return _ignore
        raise AttributeError(name)


def _ignore(*args: Any, **kwargs: Any) -> None:
    return None
