"""Scene files → index rows: one row per object and per segment, with what a cross-recording answer shows.

A row's metadata (a fixed numpy record, so tables append as raw bytes and map from disk): the recording
it comes from, its id in that scene, its parent object, its axis-aligned 3D box (min xyz, max xyz, metres,
the scene's frame) and its best view (input frame index, sensor timestamp in ns; -1 when unknown, e.g. a
version-1 scene file).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from search3d_rec.best_views import NO_VIEW
from search3d_rec.errors import InputError
from search3d_rec.scenefile import SceneFile

OBJECT_META = np.dtype(
    [
        ("recording", "<i4"),
        ("object", "<i4"),
        ("box", "<f4", (6,)),
        ("view_frame", "<i8"),
        ("view_time", "<i8"),
    ]
)
SEGMENT_META = np.dtype(
    [
        ("recording", "<i4"),
        ("segment", "<i4"),
        ("object", "<i4"),
        ("parent_row", "<i8"),  # global row of the parent object in the objects table
        ("box", "<f4", (6,)),
        ("view_frame", "<i8"),
        ("view_time", "<i8"),
    ]
)


@dataclass
class SceneRows:
    """The rows one scene contributes (features float16, unit or zero rows)."""

    name: str
    object_features: np.ndarray  # (M, D) float16
    object_meta: np.ndarray  # (M,) OBJECT_META
    segment_features: np.ndarray  # (S, D) float16
    segment_meta: np.ndarray  # (S,) SEGMENT_META; parent_row local until `place`d


def recording_name(path: str | os.PathLike) -> str:
    """A scene's recording name: its file name without `.s3d`."""
    name = Path(path).name
    return name[: -len(".s3d")] if name.endswith(".s3d") else name


def file_fingerprint(path: str | os.PathLike) -> str:
    """sha256 of the file's bytes (scene files are small: no images)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def boxes(vertices: np.ndarray, ids: np.ndarray, count: int) -> np.ndarray:
    """(count, 6) axis-aligned boxes min xyz, max xyz of the vertices of each id 0..count-1 (NaN if empty)."""
    out = np.full((count, 6), np.nan, np.float32)
    keep = np.flatnonzero((ids >= 0) & (ids < count))
    if not keep.size:
        return out
    order = keep[np.argsort(ids[keep], kind="stable")]
    sorted_ids = ids[order]
    starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
    pts = vertices[order]
    present = sorted_ids[starts]
    out[present, :3] = np.minimum.reduceat(pts, starts, axis=0)
    out[present, 3:] = np.maximum.reduceat(pts, starts, axis=0)
    return out


def scene_rows(scene: SceneFile, name: str) -> SceneRows:
    """The object and segment rows of one loaded scene (InputError when it has no features)."""
    h = scene.hierarchy
    if h.object_features is None:
        raise InputError(
            f"{scene.path}: the scene has no object features; rebuild it with `search3d-rec run`"
        )
    M, S = h.num_objects, h.num_segments
    verts = np.asarray(scene.mesh.vertices, np.float32)
    views = scene.views
    obj = np.zeros(M, OBJECT_META)
    obj["object"] = np.arange(M)
    obj["box"] = boxes(verts, np.asarray(h.object_ids), M)
    obj["view_frame"] = views.object_frame if views is not None else NO_VIEW
    obj["view_time"] = views.object_time if views is not None else NO_VIEW
    seg = np.zeros(S, SEGMENT_META)
    seg_feats = np.zeros((0, scene.encoder_dim), np.float16)
    if h.segment_features is not None and S:
        seg["segment"] = np.arange(S)
        seg["object"] = h.segment_object
        seg["parent_row"] = h.segment_object
        seg["box"] = boxes(verts, np.asarray(h.segment_ids), S)
        seg["view_frame"] = views.segment_frame if views is not None else NO_VIEW
        seg["view_time"] = views.segment_time if views is not None else NO_VIEW
        seg_feats = np.asarray(h.segment_features, np.float16)
    else:
        seg = seg[:0]
    return SceneRows(name, np.asarray(h.object_features, np.float16), obj, seg_feats, seg)
