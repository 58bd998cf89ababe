"""Vision-language features for objects (paper step 4, §3.3–3.4) and segments (step 5, §5.2–5.4).

Object feature: for each of an object's top-K views, crops at L levels around its visible pixels, each crop
encoded to a unit vector, the object feature is their mean. Segment feature: every sampled frame is split
into 2D regions, each region's (expanded) crop is encoded, the region's unit vector is the feature of all
its pixels, and every mesh vertex that passes the fusion visibility test adds its pixel's feature to its
3D segment; the sums are L2-normalised at the end.

Both results are L2-normalised rows (zero rows for never-seen objects/segments). The release saves the
object mean *without* normalising it (§3.4, §12 #9); we normalise so every feature is ready for cosine.
No H×W×D feature map is ever built: a frame is held as its label map plus one vector per region.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Callable, Sequence

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp

from search3d_rec.crops import crop_boxes, cut
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Frame, Mesh, Scan
from search3d_rec.visibility import ObjectViews, project, read_posed_frames, segment_visible

log = logging.getLogger("search3d_rec")

OnCrops = Callable[[int, list[np.ndarray], np.ndarray], None]
OnLabelMap = Callable[[Frame, np.ndarray], None]


def normalize_rows(x: np.ndarray, eps: float = 1e-5) -> np.ndarray:
    """Rows divided by their L2 norm; rows with norm ≤ eps become zero."""
    x = np.asarray(x, dtype=np.float64)
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return np.where(n > eps, x / np.where(n > eps, n, 1.0), 0.0).astype(np.float32)


def encode_crops(encoder, crops: Sequence[np.ndarray], batch_size: int = 32) -> np.ndarray:
    """Unit image embeddings (n, D) float32 of the crops, encoded in batches."""
    out = np.zeros((len(crops), int(encoder.dim)), dtype=np.float32)
    for s in range(0, len(crops), batch_size):
        emb = np.asarray(encoder.encode_images(list(crops[s : s + batch_size])), dtype=np.float32)
        if emb.shape != (min(batch_size, len(crops) - s), int(encoder.dim)):
            raise InputError(f"encoder {encoder.name} returned {emb.shape} for {len(crops[s : s + batch_size])} crops")
        out[s : s + batch_size] = emb
    return normalize_rows(out, eps=0.0)


# --------------------------------------------------------------------------- objects (step 4)


def object_features(
    scan: Scan,
    views: ObjectViews,
    encoder,
    levels: int = 3,
    ratio: float = 0.1,
    on_crops: OnCrops | None = None,
    batch_size: int = 32,
) -> np.ndarray:
    """(M, D) float32: L2-normalised mean of the unit crop embeddings over each object's top views.

    Only the top views' frames are read, each once. Crops of many objects share encoder batches.
    `on_crops(object_id, crops, boxes)` gets, once per seen object, its crops and rows
    (frame_index, level, x1, y1, x2, y2).
    """
    M, D = views.num_objects, int(encoder.dim)
    jobs: dict[int, list[tuple[int, int]]] = defaultdict(list)  # position -> [(object, view slot)]
    for o in range(M):
        for j, pos in enumerate(views.top_views[o]):
            jobs[int(pos)].append((o, j))
    remaining = np.array([len(views.top_views[o]) for o in range(M)])
    sums = np.zeros((M, D), dtype=np.float64)
    pending_crops: list[np.ndarray] = []
    pending_obj: list[int] = []
    kept_crops: dict[int, list[np.ndarray]] = defaultdict(list)  # only for on_crops
    kept_rows: dict[int, list[tuple[int, ...]]] = defaultdict(list)

    def flush() -> None:
        if pending_crops:
            np.add.at(sums, np.asarray(pending_obj), encode_crops(encoder, pending_crops, batch_size))
            pending_crops.clear()
            pending_obj.clear()

    for pos, frame in read_posed_frames(scan, np.array(sorted(jobs), dtype=np.int64)):
        H, W = frame.color.shape[:2]
        for o, j in jobs[pos]:
            x1, y1, x2, y2 = (int(b) for b in views.top_boxes[o][j])
            for level, box in enumerate(crop_boxes(x1, y1, x2, y2, W, H, levels, ratio)):
                crop = cut(frame.color, box)
                pending_crops.append(crop)
                pending_obj.append(o)
                if on_crops is not None:
                    kept_crops[o].append(crop)
                    kept_rows[o].append((frame.index, level, *(int(b) for b in box)))
            remaining[o] -= 1
            if on_crops is not None and remaining[o] == 0:
                on_crops(o, kept_crops.pop(o), np.asarray(kept_rows.pop(o), dtype=np.int64))
        if len(pending_crops) >= batch_size:
            flush()
    flush()
    if on_crops is not None:  # objects whose last view could not be read
        for o in sorted(kept_crops):
            on_crops(o, kept_crops[o], np.asarray(kept_rows[o], dtype=np.int64))
    # mean of unit vectors, then normalised (the release stops at the mean); zero rows stay zero
    return normalize_rows(sums)


# --------------------------------------------------------------------------- segments (step 5)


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
        raise InputError(f"segment_ids must have one entry per mesh vertex ({mesh.num_vertices}), got {seg.shape}")
    if seg.size and (seg.min() < -1 or seg.max() >= S):
        raise InputError(f"segment_ids must lie in [-1, {S - 1}]")
    if rel_tol <= 0 or border < 0 or expand < 0:
        raise InputError(f"need rel_tol > 0, border >= 0, expand >= 0 (got {rel_tol}, {border}, {expand})")
    keep = np.flatnonzero(seg >= 0)
    acc = fused_sums(scan, mesh.vertices[keep], seg[keep].astype(np.int64), S, positions, encoder, segmenter,
                     rel_tol, border, expand, on_label_map, batch_size)
    return normalize_rows(acc, eps=1e-5)


def fused_sums(scan: Scan, verts: np.ndarray, group: np.ndarray, n_groups: int, positions: np.ndarray, encoder,
               segmenter, rel_tol: float = 0.25, border: int = 10, expand: float = 0.1,
               on_label_map: OnLabelMap | None = None, batch_size: int = 32) -> np.ndarray:
    """(n_groups, D) float64 unnormalised sums of the 2D-region features that reach each vertex group
    (`group[i]` of vertex `verts[i]`) over the sampled frames — the fusion loop of `segment_features`;
    sums of groups add up, so one pass can serve several segmentations of a mesh."""
    acc = np.zeros((n_groups, int(encoder.dim)), dtype=np.float64)
    positions = np.asarray(positions, dtype=np.int64).reshape(-1)
    for _, frame in read_posed_frames(scan, positions):
        labels = np.asarray(segmenter(frame.color, frame.depth, frame.K), dtype=np.int32)
        if labels.shape != frame.depth.shape:
            raise InputError(f"segmenter {segmenter.name} returned {labels.shape}, expected {frame.depth.shape}")
        if on_label_map is not None:
            on_label_map(frame, labels)
        if labels.max() <= 0:
            log.info("frame %s: no 2D region, skipped in segment fusion", frame.name or frame.index)
            continue
        feats = region_features(frame.color, labels, encoder, expand, batch_size)
        acc += fuse_frame(frame, labels, feats, verts, group, n_groups, rel_tol, border)
    return acc
