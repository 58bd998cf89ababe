"""The Search3D tree: scene → class-agnostic objects → geometric segments, as per-vertex id arrays.

Every segment lies inside exactly one object (segmentation runs per object). Ids are contiguous and
stable: objects keep the order of their proposal; segments are numbered object by object, and within an
object in order of their smallest vertex index.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from search3d_rec.atomic import atomic_output
from search3d_rec.errors import InputError
from search3d_rec.jsonable import to_jsonable
from search3d_rec.objects.proposals import ObjectProposals
from search3d_rec.parts import SEARCH3D_CLEANUP_MIN, SEARCH3D_K, SEARCH3D_MIN_VERTICES, segment_object_stages
from search3d_rec.scan import Mesh

FORMAT_VERSION = 1


@dataclass
class Hierarchy:
    """The scene tree: per-vertex object and segment ids, each segment's object, and their features."""

    object_ids: np.ndarray  # (N,) int32 per mesh vertex, -1 = no object
    segment_ids: np.ndarray  # (N,) int32 per mesh vertex, -1 = no segment; global ids 0..S-1
    segment_object: np.ndarray  # (S,) int32: the object each segment belongs to
    num_objects: int
    object_scores: np.ndarray | None = None  # (M,) proposal confidences when the backend has them
    object_features: np.ndarray | None = None  # (M, D) float32, L2-normalised (zero rows: never seen)
    segment_features: np.ndarray | None = None  # (S, D) float32, L2-normalised
    params: dict = field(default_factory=dict)
    # (N,) int32 segment ids before the small-segment clean-up (global, numbered like segment_ids); None
    # when not kept. Lets a viewer show what the < cleanup_min pass changed.
    segment_ids_raw: np.ndarray | None = None

    @property
    def num_segments(self) -> int:
        return int(self.segment_object.shape[0])

    def object_vertices(self, o: int) -> np.ndarray:
        return np.flatnonzero(self.object_ids == o)

    def segment_vertices(self, s: int) -> np.ndarray:
        return np.flatnonzero(self.segment_ids == s)

    def segments_of(self, o: int) -> np.ndarray:
        return np.flatnonzero(self.segment_object == o)

    def object_of_segment(self, s: int) -> int:
        return int(self.segment_object[s])

    def segment_sizes(self) -> np.ndarray:
        """(S,) vertex count of every segment."""
        ids = self.segment_ids[self.segment_ids >= 0]
        return np.bincount(ids, minlength=self.num_segments)

    def object_masks(self) -> list[np.ndarray]:
        """Sorted vertex indices of every object, in id order."""
        return _group(self.object_ids, self.num_objects)

    def segment_masks(self) -> list[np.ndarray]:
        """Sorted vertex indices of every segment, in id order."""
        return _group(self.segment_ids, self.num_segments)


def _group(ids: np.ndarray, count: int) -> list[np.ndarray]:
    """Vertex indices per id 0..count-1 (sorted), in one pass."""
    valid = np.flatnonzero(ids >= 0)
    order = valid[np.argsort(ids[valid], kind="stable")]
    bounds = np.searchsorted(ids[order], np.arange(count + 1))
    return [order[bounds[i] : bounds[i + 1]] for i in range(count)]


def build_hierarchy(
    mesh: Mesh,
    proposals: ObjectProposals,
    k: float = SEARCH3D_K,
    min_vertices: int = SEARCH3D_MIN_VERTICES,
    cleanup_min: int = SEARCH3D_CLEANUP_MIN,
    keep_raw: bool = True,
) -> Hierarchy:
    """Segment every proposed object (Felzenszwalb + clean-up) and assemble the per-vertex id arrays.

    Objects are numbered in proposal order. Masks must not overlap (every backend guarantees it); an
    object with no face inside it still gets one segment (its vertices), so no object is ever dropped.
    """
    n = mesh.num_vertices
    object_ids = np.full(n, -1, dtype=np.int32)
    segment_ids = np.full(n, -1, dtype=np.int32)
    segment_raw = np.full(n, -1, dtype=np.int32) if keep_raw else None
    segment_object: list[np.ndarray] = []
    next_seg = next_raw = 0
    for o, mask in enumerate(proposals.masks):
        mask = np.unique(np.asarray(mask, dtype=np.int64))
        if mask.size and (mask[0] < 0 or mask[-1] >= n):
            raise InputError(
                f"object {o} indexes vertices outside the mesh's {n}; use masks made for this mesh"
            )
        if np.any(object_ids[mask] >= 0):
            raise InputError(f"object {o} overlaps an earlier object; resolve overlaps before building")
        object_ids[mask] = o
        if mask.size == 0:
            continue
        labels, raw = segment_object_stages(mesh, mask, k, min_vertices, cleanup_min)
        segment_ids[mask] = labels + next_seg
        count = int(labels.max()) + 1
        segment_object.append(np.full(count, o, dtype=np.int32))
        next_seg += count
        if segment_raw is not None:
            segment_raw[mask] = raw + next_raw
            next_raw += int(raw.max()) + 1
    return Hierarchy(
        object_ids=object_ids,
        segment_ids=segment_ids,
        segment_object=np.concatenate(segment_object) if segment_object else np.zeros(0, np.int32),
        num_objects=len(proposals.masks),
        object_scores=None if proposals.scores is None else np.asarray(proposals.scores, np.float32),
        params={
            "object_backend": proposals.backend,
            "k": float(k),
            "min_vertices": int(min_vertices),
            "cleanup_min": int(cleanup_min),
        },
        segment_ids_raw=segment_raw,
    )


def part_scores(gt_part: np.ndarray, h: Hierarchy) -> tuple[float, float]:
    """(mean segment purity, mean segments per GT part)."""
    part = np.where(gt_part >= 0, gt_part + 1, 0)  # 0 = no part (structure)
    seg = h.segment_ids
    has = seg >= 0
    counts = np.zeros((h.num_segments, part.max() + 1))
    np.add.at(counts, (seg[has], part[has]), 1)
    purity = counts.max(axis=1) / np.maximum(counts.sum(axis=1), 1)
    majority = counts.argmax(axis=1)
    per_part = np.bincount(majority[majority > 0])
    per_part = per_part[per_part > 0]
    return float(purity.mean()), float(per_part.mean()) if per_part.size else 0.0


_ARRAYS = ("object_ids", "segment_ids", "segment_object", "object_scores", "segment_ids_raw")
_FEATURES = ("object_features", "segment_features")


def save_hierarchy(path: str | Path, h: Hierarchy) -> Path:
    """Write `h` as an .npz (features float16 on disk, params as JSON), via a temp file and rename."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "format_version": np.array(FORMAT_VERSION),
        "num_objects": np.array(h.num_objects),
        "params_json": np.array(json.dumps(to_jsonable(h.params, strict=False), sort_keys=True)),
    }
    for name in _ARRAYS:
        value = getattr(h, name)
        if value is not None:
            arrays[name] = np.asarray(value)
    for name in _FEATURES:
        value = getattr(h, name)
        if value is not None:
            arrays[name] = np.asarray(value, dtype=np.float16)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as fh:
        np.savez_compressed(fh, **arrays)
    return path


def load_hierarchy(path: str | Path) -> Hierarchy:
    """Read a file written by `save_hierarchy` (features back as float32)."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise InputError(
            f"cannot read hierarchy file {path} ({err}); give a file written by save_hierarchy"
        ) from err
    with z:
        if "format_version" not in z.files or int(z["format_version"]) > FORMAT_VERSION:
            raise InputError(f"{path} is not a hierarchy file of version ≤ {FORMAT_VERSION}; rebuild it")

        def get(name: str, dtype) -> np.ndarray | None:
            return z[name].astype(dtype) if name in z.files else None

        return Hierarchy(
            object_ids=get("object_ids", np.int32),
            segment_ids=get("segment_ids", np.int32),
            segment_object=get("segment_object", np.int32),
            num_objects=int(z["num_objects"]),
            object_scores=get("object_scores", np.float32),
            object_features=get("object_features", np.float32),
            segment_features=get("segment_features", np.float32),
            params=json.loads(str(z["params_json"])),
            segment_ids_raw=get("segment_ids_raw", np.int32),
        )
