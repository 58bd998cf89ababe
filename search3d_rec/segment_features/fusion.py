"""Segment features (paper step 5, §5.2–5.4): every sampled frame is split into 2D regions, each region's
(expanded) crop is encoded, the region's unit vector is the feature of all its pixels, and every mesh vertex
that passes the fusion visibility test adds its pixel's feature to its 3D segment; the sums are
L2-normalised at the end (zero rows for segments no view saw).

No H×W×D feature map is ever built: a frame is held as its label map plus one vector per region."""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp

from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.memory import release_free_heap
from search3d_rec.object_features.crops import crop_boxes, cut
from search3d_rec.object_features.encode import batch_of, encode_crops
from search3d_rec.object_features.views import project, read_posed_frames, segment_visible
from search3d_rec.scan import Frame, Mesh, Scan

log = logging.getLogger("search3d_rec")


OnLabelMap = Callable[[Frame, np.ndarray], None]
SegmenterDepth = Callable[[Frame], np.ndarray]  # the depth the 2D segmenter sees (segment_depth.py)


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


def region_crops(color: np.ndarray, labels: np.ndarray, expand: float = 0.1) -> tuple[list[np.ndarray], list]:
    """The expanded crops of regions 1..R and their boxes as keys (regions with the same box share a crop)."""
    boxes = region_boxes(labels, expand)
    return [cut(color, b) for b in boxes], [tuple(int(x) for x in b) for b in boxes]


def region_features(
    color: np.ndarray, labels: np.ndarray, encoder, expand: float = 0.1, batch_size: int | None = None
) -> np.ndarray:
    """(R, D) unit embeddings of the expanded crops of regions 1..R (row r-1 is region r)."""
    crops, keys = region_crops(color, labels, expand)
    return encode_crops(encoder, crops, batch_size, keys=keys)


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
    counts = frame_hits(frame, labels, vertices, vertex_segment, num_segments, rel_tol, border)
    return counts @ feats.astype(np.float64)


def frame_hits(
    frame: Frame,
    labels: np.ndarray,
    vertices: np.ndarray,
    vertex_segment: np.ndarray,
    num_segments: int,
    rel_tol: float = 0.25,
    border: int = 10,
) -> sp.csr_matrix:
    """(S, R) sparse counts of this frame's visible vertices of segment s whose pixel lies in region r."""
    u, v, z = project(vertices, frame.K, frame.world_to_cam)
    idx, lin = segment_visible(u, v, z, frame.depth, rel_tol, border)
    region = labels.reshape(-1)[lin]
    hit = region > 0
    return sp.coo_matrix(
        (np.ones(int(hit.sum())), (vertex_segment[idx[hit]], region[hit] - 1)),
        shape=(num_segments, int(labels.max())),
    ).tocsr()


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
    batch_size: int | None = None,
    segmenter_depth: SegmenterDepth | None = None,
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
        segmenter_depth=segmenter_depth,
    )
    return normalize_rows(acc)


def segmented_frames(frames: Iterable[tuple[int, Frame]], segmenter, ahead: int = 2,
                     depth_of: SegmenterDepth | None = None) -> Iterator[tuple[Frame, np.ndarray]]:
    """(frame, 2D label map) in frame order; the segmenter runs on one worker thread up to `ahead` frames in
    front of the caller (its compiled kernels and OpenCV release the GIL), so segmenting the next frames
    overlaps encoding this one. At most `ahead` + 1 frames are held. `depth_of(frame)` is the depth the
    segmenter sees (default: the frame's own), computed here, on the caller's thread."""
    uses_depth = getattr(segmenter, "uses_depth", True)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="segments2d") as pool:
        pending: deque = deque()
        for _, frame in frames:
            depth = (frame.depth if depth_of is None else depth_of(frame)) if uses_depth else None
            pending.append((frame, pool.submit(segmenter, frame.color, depth, frame.K)))
            if len(pending) > ahead:
                done, labels = pending.popleft()
                yield done, labels.result()
        while pending:
            done, labels = pending.popleft()
            yield done, labels.result()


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
    batch_size: int | None = None,
    max_pending_pixels: int = 8_000_000,
    segmenter_depth: SegmenterDepth | None = None,
) -> np.ndarray:
    """(n_groups, D) float64 unnormalised sums of the 2D-region features that reach each vertex group
    (`group[i]` of vertex `verts[i]`) over the sampled frames — the fusion loop of `segment_features`;
    sums of groups add up, so one pass can serve several segmentations of a mesh.

    Region crops of consecutive frames are pooled into full encoder batches (default: the encoder's batch
    size; held crops are capped at `max_pending_pixels`); each frame keeps only its sparse
    (groups × regions) hit counts until its regions are encoded. The segmenter sees
    `segmenter_depth(frame)` (default: the sensor depth); the visibility test uses the sensor's."""
    acc = np.zeros((n_groups, int(encoder.dim)), dtype=np.float64)
    positions = np.asarray(positions, dtype=np.int64).reshape(-1)
    batch_size = batch_of(encoder, batch_size)
    crops: list[np.ndarray] = []
    keys: list[tuple] = []
    hits: list[sp.csr_matrix] = []  # one per pending frame, its regions in order in `crops`
    pixels = 0

    def flush() -> None:
        nonlocal pixels
        if crops:
            feats = encode_crops(encoder, crops, batch_size, keys=keys).astype(np.float64)
            start = 0
            for counts in hits:
                acc[:] += counts @ feats[start : start + counts.shape[1]]
                start += counts.shape[1]
        crops.clear()
        keys.clear()
        hits.clear()
        pixels = 0
        release_free_heap()  # the batch's crops and activations (search3d_rec.memory)

    frames = read_posed_frames(scan, positions)
    for frame, labels in segmented_frames(frames, segmenter, depth_of=segmenter_depth):
        labels = np.asarray(labels, dtype=np.int32)
        if labels.shape != frame.depth.shape:
            raise InputError(
                f"segmenter {segmenter.name} returned {labels.shape}, expected {frame.depth.shape}"
            )
        if on_label_map is not None:
            on_label_map(frame, labels)
        if labels.max() <= 0:
            log.info("frame %s: no 2D region, skipped in segment fusion", frame.name or frame.index)
            continue
        frame_crops, boxes = region_crops(frame.color, labels, expand)
        hits.append(frame_hits(frame, labels, verts, group, n_groups, rel_tol, border))
        crops.extend(frame_crops)
        keys.extend((frame.index, *b) for b in boxes)
        pixels += sum(c.shape[0] * c.shape[1] for c in frame_crops)
        if len(crops) >= batch_size or pixels >= max_pending_pixels:
            flush()
        else:
            release_free_heap()  # this frame's projections and crop boxes
    flush()
    return acc
