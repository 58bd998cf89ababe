"""Ground truth carried from a labelled mesh to another mesh of the same scene (a TSDF reconstruction).

A reconstructed vertex takes every label of the nearest labelled vertex when that one lies within
`max_distance` (default 5 cm: 2.5 voxels of the 2 cm fusion grid, and well above the sensor's axial noise
up to 3 m); farther vertices — surface the reconstruction invented, noise, fused-in flying pixels — are
unlabelled (-1 everywhere), so they count as background in every metric.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from search3d_rec.scan import GroundTruth

TRANSFER_DISTANCE = 0.05  # metres

_PER_VERTEX = ("object_instance", "part_instance", "object_class", "part_class", "material", "color_name")


def nearest_labels(
    source_vertices: np.ndarray, target_vertices: np.ndarray, max_distance: float = TRANSFER_DISTANCE
) -> np.ndarray:
    """(M,) index of each target vertex's nearest source vertex, -1 where none lies within max_distance."""
    if len(source_vertices) == 0 or len(target_vertices) == 0:
        return np.full(len(target_vertices), -1, dtype=np.int64)
    dist, idx = cKDTree(np.asarray(source_vertices, np.float64)).query(
        np.asarray(target_vertices, np.float64), distance_upper_bound=max_distance
    )
    return np.where(np.isfinite(dist), idx, -1).astype(np.int64)


def transfer_ground_truth(
    source_vertices: np.ndarray,
    gt: GroundTruth,
    target_vertices: np.ndarray,
    max_distance: float = TRANSFER_DISTANCE,
) -> GroundTruth:
    """`gt` (per source vertex) as per-target-vertex ground truth by nearest source vertex within
    `max_distance`; targets without one get -1 in every field. Label lists are shared."""
    nearest = nearest_labels(source_vertices, target_vertices, max_distance)
    has = nearest >= 0
    fields = {}
    for name in _PER_VERTEX:
        values = np.full(len(target_vertices), -1, dtype=np.int32)
        values[has] = np.asarray(getattr(gt, name))[nearest[has]]
        fields[name] = values
    return GroundTruth(
        **fields,
        object_labels=list(gt.object_labels),
        part_labels=list(gt.part_labels),
        material_labels=list(gt.material_labels),
        color_labels=list(gt.color_labels),
    )
