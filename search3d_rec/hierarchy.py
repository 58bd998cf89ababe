"""The Search3D tree: scene → class-agnostic objects → geometric segments, as per-vertex id arrays.

Every segment lies inside exactly one object (segmentation runs per object). Ids are contiguous and
stable: objects keep the order of their proposal; segments are numbered object by object.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Hierarchy:
    object_ids: np.ndarray  # (N,) int32 per mesh vertex, -1 = no object
    segment_ids: np.ndarray  # (N,) int32 per mesh vertex, -1 = no segment; global ids 0..S-1
    segment_object: np.ndarray  # (S,) int32: the object each segment belongs to
    num_objects: int
    object_scores: np.ndarray | None = None  # (M,) proposal confidences when the backend has them
    object_features: np.ndarray | None = None  # (M, D) float32, L2-normalised (zero rows: never seen)
    segment_features: np.ndarray | None = None  # (S, D) float32, L2-normalised
    params: dict = field(default_factory=dict)

    @property
    def num_segments(self) -> int:
        return int(self.segment_object.shape[0])

    def object_vertices(self, o: int) -> np.ndarray:
        return np.flatnonzero(self.object_ids == o)

    def segment_vertices(self, s: int) -> np.ndarray:
        return np.flatnonzero(self.segment_ids == s)

    def segments_of(self, o: int) -> np.ndarray:
        return np.flatnonzero(self.segment_object == o)
