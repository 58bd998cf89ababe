"""Segment features (paper step 5, §5.2–5.4): every sampled frame is split into 2D regions, each region's
(expanded) crop is encoded, the region's unit vector is the feature of all its pixels, and every mesh vertex
that passes the fusion visibility test adds its pixel's feature to its 3D segment; the sums are
L2-normalised at the end (zero rows for segments no view saw).

No H×W×D feature map is ever built: a frame is held as its label map plus one vector per region."""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp

from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.object_features.crops import crop_boxes, cut
from search3d_rec.object_features.encode import encode_crops
from search3d_rec.object_features.views import project, read_posed_frames, segment_visible
from search3d_rec.scan import Frame, Mesh, Scan

log = logging.getLogger("search3d_rec")


OnLabelMap = Callable[[Frame, np.ndarray], None]


def region_boxes(labels: np.ndarray, expand: float = 0.1) -> np.ndarray:
    """(R, 4) exclusive boxes of regions 1..R, each grown once by floor(expand·w), floor(expand·h), clipped."""
    H, W = labels.shape
    boxes = []
    for r, sl in enumerate(ndi.find_objects(labels)):
        if sl is None:
            raise InputError(f"label map is not contiguous: region {r + 1} is empty")
        y, x = sl
        boxes.append(crop_boxes(x.start, y.start, x.stop, y.stop, W, H, levels=2, ratio=expand)[1])
    return np.asarray(boxes, dtype=np.int32).reshape(-1, 4)


def region_features(
    color: np.ndarray, labels: np.ndarray, encoder, expand: float = 0.1, batch_size: int = 32
) -> np.ndarray:
    """(R, D) unit embeddings of the expanded crops of regions 1..R (row r-1 is region r)."""
    boxes = region_boxes(labels, expand)
    return encode_crops(encoder, [cut(color, b) for b in boxes], batch_size)


def fuse_frame(
    frame: Frame,
    labels: np.ndarray,
    feats: np.ndarray,
    vertices: np.ndarray,
    vertex_segment: np.ndarray,
    num_segments: int,
    rel_tol: float = 0.25,
    border: int = 10,
) -> np.ndarray:
    """(S, D) sum over this frame's visible vertices of their pixel's region feature.

    Computed as (segments × regions hit counts) @ region features, so no per-pixel feature map exists.
    """
    u, v, z = project(vertices, frame.K, frame.world_to_cam)
    idx, lin = segment_visible(u, v, z, frame.depth, rel_tol, border)
    region = labels.reshape(-1)[lin]
    hit = region > 0
    counts = sp.coo_matrix(
        (np.ones(int(hit.sum())), (vertex_segment[idx[hit]], region[hit] - 1)),
        shape=(num_segments, feats.shape[0]),
    ).tocsr()
    return counts @ feats.astype(np.float64)


def segment_features(
    scan: Scan,
    mesh: Mesh,
    hierarchy: Hierarchy,
    positions: np.ndarray,
    encoder,
    segmenter,
    rel_tol: float = 0.25,
    border: int = 10,
    expand: float = 0.1,
    on_label_map: OnLabelMap | None = None,
    batch_size: int = 32,
) -> np.ndarray:
    """(S, D) float32 L2-normalised segment features fused over the sampled frames (§5.2–5.4)."""
    seg = np.asarray(hierarchy.segment_ids)
    S = hierarchy.num_segments
    if seg.shape != (mesh.num_vertices,):
        raise InputError(
            f"segment_ids must have one entry per mesh vertex ({mesh.num_vertices}), got {seg.shape}"
        )
    if seg.size and (seg.min() < -1 or seg.max() >= S):
        raise InputError(f"segment_ids must lie in [-1, {S - 1}]")
    if rel_tol <= 0 or border < 0 or expand < 0:
        raise InputError(f"need rel_tol > 0, border >= 0, expand >= 0 (got {rel_tol}, {border}, {expand})")
    keep = np.flatnonzero(seg >= 0)
    acc = fused_sums(
        scan,
        mesh.vertices[keep],
        seg[keep].astype(np.int64),
        S,
        positions,
        encoder,
        segmenter,
        rel_tol,
        border,
        expand,
        on_label_map,
        batch_size,
    )
    return normalize_rows(acc)


def fused_sums(
    scan: Scan,
    verts: np.ndarray,
    group: np.ndarray,
    n_groups: int,
    positions: np.ndarray,
    encoder,
    segmenter,
    rel_tol: float = 0.25,
    border: int = 10,
    expand: float = 0.1,
    on_label_map: OnLabelMap | None = None,
    batch_size: int = 32,
) -> np.ndarray:
    """(n_groups, D) float64 unnormalised sums of the 2D-region features that reach each vertex group
    (`group[i]` of vertex `verts[i]`) over the sampled frames — the fusion loop of `segment_features`;
    sums of groups add up, so one pass can serve several segmentations of a mesh."""
    acc = np.zeros((n_groups, int(encoder.dim)), dtype=np.float64)
    positions = np.asarray(positions, dtype=np.int64).reshape(-1)
    for _, frame in read_posed_frames(scan, positions):
        labels = np.asarray(segmenter(frame.color, frame.depth, frame.K), dtype=np.int32)
        if labels.shape != frame.depth.shape:
            raise InputError(
                f"segmenter {segmenter.name} returned {labels.shape}, expected {frame.depth.shape}"
            )
        if on_label_map is not None:
            on_label_map(frame, labels)
        if labels.max() <= 0:
            log.info("frame %s: no 2D region, skipped in segment fusion", frame.name or frame.index)
            continue
        feats = region_features(frame.color, labels, encoder, expand, batch_size)
        acc += fuse_frame(frame, labels, feats, verts, group, n_groups, rel_tol, border)
    return acc
