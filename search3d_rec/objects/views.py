"""The multi-view 2D-mask object backend (``--objects views``): 2D regions of sampled frames lifted to the
mesh and merged by view consensus.

The idea of training-free 3D instance methods such as MaskClustering (Yan et al., CVPR 2024) and OVIR-3D
(Lu et al., CoRL 2023), in our own formulation:

1. Structure (floor, walls, ceiling) is removed with the geometric backend's planes.
2. Every sampled frame is cut into 2D regions (a coarse setting of the weight-free graph segmenter —
   depth steps and creases separate objects — or SAM with a checkpoint). Each region becomes a *mask*: the
   mesh vertices that project into it and pass a depth test against the frame's own depth.
3. For a mask `a` and a frame `k` that sees at least `observe` of its vertices, `k` *contains* `a` when
   at least `contain` of them fall into one region of `k`. Two masks have view consensus
   supporters / observers, where observers are the frames that see both and supporters the frames that
   contain both in the same region. Masks are merged when their consensus reaches `consensus` and at least
   `min_observers` frames observe both (MaskClustering's rule: what several views keep together is one
   object; one view that lumps two things together is outvoted).
4. Each vertex takes the cluster most of its masks belong to; clusters are split into mesh-connected
   pieces, and pieces under `min_vertices` or lying flat on a structural plane are dropped.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from search3d_rec.errors import InputError
from search3d_rec.objects.geometric import cluster_vertices
from search3d_rec.objects.planes import (
    find_structure_planes,
    hugs_structure,
    sample_surface,
    structure_vertices,
)
from search3d_rec.objects.proposals import ObjectProposals
from search3d_rec.scan import Mesh, Scan

log = logging.getLogger("search3d_rec")

NOT_SEEN = -2  # frame does not observe the mask
SPLIT = -1  # frame observes the mask but splits it


def coarse_segmenter(spec: str = "default"):
    """Object-level 2D regions: the graph segmenter with a coarse threshold, or SAM ('sam:CKPT')."""
    from search3d_rec.segment_features.segments2d import GraphSegmenter, get_segmenter

    if spec == "default":
        return GraphSegmenter(
            k=4000.0, min_size=1500, depth_weight=3000.0, normal_weight=200.0, name="coarse"
        )
    return get_segmenter(spec)


def frame_labels(
    scan: Scan, vertices: np.ndarray, positions: np.ndarray, segmenter, depth_tol: float
) -> np.ndarray:
    """(N, F) int32: the 2D region (1..R) each vertex falls into in each sampled frame; 0 = not seen."""
    from search3d_rec.object_features.views import project

    out = np.zeros((len(vertices), len(positions)), np.int32)
    for j, frame in enumerate(scan.iter_frames(positions.tolist())):
        labels = segmenter(frame.color, frame.depth, frame.K)
        u, v, z = project(vertices, frame.K, np.linalg.inv(frame.cam_to_world))
        h, w = frame.depth.shape
        inside = np.flatnonzero((z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h))
        ui, vi = u[inside].astype(np.int64), v[inside].astype(np.int64)
        d = frame.depth[vi, ui]
        ok = (d > 0) & (np.abs(d - z[inside]) <= depth_tol * np.maximum(1.0, z[inside]))
        out[inside[ok], j] = labels[vi[ok], ui[ok]]
    return out


def lift_masks(labels: np.ndarray, min_mask: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Masks (vertex indices) of every (frame, region) with ≥ `min_mask` vertices, and each one's frame."""
    masks, frames = [], []
    for j in range(labels.shape[1]):
        col = labels[:, j]
        seen = np.flatnonzero(col > 0)
        order = seen[np.argsort(col[seen], kind="stable")]
        bounds = np.flatnonzero(np.diff(col[order])) + 1
        for group in np.split(order, bounds):
            if group.size >= min_mask:
                masks.append(np.sort(group))
                frames.append(j)
    return masks, np.asarray(frames, np.int64)


def containment(
    masks: list[np.ndarray], frames: np.ndarray, labels: np.ndarray, observe: float, contain: float
) -> np.ndarray:
    """(M, F) int64: the mask id of frame k's region that contains mask a, SPLIT, or NOT_SEEN."""
    mask_id = {
        (int(f), int(lab)): i
        for i, (f, m) in enumerate(zip(frames, masks, strict=True))
        for lab in [labels[m[0], f]]
    }
    out = np.full((len(masks), labels.shape[1]), NOT_SEEN, np.int64)
    for a, m in enumerate(masks):
        sub = labels[m]  # (|a|, F)
        seen = (sub > 0).sum(axis=0)
        for k in np.flatnonzero(seen >= observe * len(m)):
            values, counts = np.unique(sub[sub[:, k] > 0, k], return_counts=True)
            best = int(np.argmax(counts))
            region = mask_id.get((int(k), int(values[best])))
            out[a, k] = region if counts[best] >= contain * seen[k] and region is not None else SPLIT
    return out


def consensus_clusters(contained: np.ndarray, consensus: float, min_observers: int) -> np.ndarray:
    """(M,) cluster id of every mask: connected components of the pairs with view consensus ≥ threshold."""
    m = len(contained)
    observers = np.zeros((m, m), np.int32)
    supporters = np.zeros((m, m), np.int32)
    for k in range(contained.shape[1]):
        col = contained[:, k]
        seen = col != NOT_SEEN
        observers += seen[:, None] & seen[None, :]
        supporters += (col[:, None] == col[None, :]) & (col[:, None] >= 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = supporters / np.maximum(observers, 1)
    a, b = np.nonzero(np.triu((observers >= min_observers) & (rate >= consensus), 1))
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(m, m))
    return connected_components(graph, directed=False)[1]


def views_objects(
    mesh: Mesh,
    scan: Scan | None,
    frame_step: int = 2,
    segmenter: str = "default",
    depth_tol: float = 0.05,
    min_mask: int = 50,
    observe: float = 0.3,
    contain: float = 0.6,
    consensus: float = 0.6,
    min_observers: int = 2,
    min_vertices: int = 200,
    plane_distance: float = 0.03,
    up: tuple[float, float, float] | None = (0.0, 0.0, 1.0),
    seed: int = 0,
) -> ObjectProposals:
    """Objects from multi-view 2D regions merged by view consensus (see module docstring)."""
    if scan is None or len(scan) == 0:
        raise InputError("object backend 'views' needs the posed frames; use 'geometric' for a bare mesh")
    if mesh.num_vertices == 0:
        return ObjectProposals([], None, "views")
    planes = find_structure_planes(
        sample_surface(mesh, 20000, seed),
        plane_distance,
        up=None if up is None else np.asarray(up),
        seed=seed,
    )
    candidates = np.flatnonzero(~structure_vertices(mesh, planes, plane_distance))
    positions = np.arange(0, len(scan), frame_step, dtype=np.int64)
    labels = frame_labels(scan, mesh.vertices[candidates], positions, coarse_segmenter(segmenter), depth_tol)
    masks, frames = lift_masks(labels, min_mask)
    if not masks:
        return ObjectProposals([], None, "views")
    cluster = consensus_clusters(
        containment(masks, frames, labels, observe, contain), consensus, min_observers
    )
    votes = coo_matrix(
        (
            np.ones(sum(len(m) for m in masks)),
            (np.concatenate(masks), np.repeat(cluster, [len(m) for m in masks])),
        ),
        shape=(len(candidates), int(cluster.max()) + 1),
    ).tocsr()
    voted = np.asarray(votes.sum(axis=1)).ravel() > 0
    owner = np.where(voted, np.asarray(votes.argmax(axis=1)).ravel(), -1)
    out = []
    for c in np.unique(owner[owner >= 0]):
        keep = np.zeros(mesh.num_vertices, bool)
        keep[candidates[owner == c]] = True
        for piece in cluster_vertices(mesh, keep, radius=0.03, min_vertices=min_vertices, min_extent=0.1):
            if not hugs_structure(mesh.vertices[piece], planes, 3 * plane_distance):
                out.append(piece)
    out.sort(key=lambda m: int(m[0]))
    log.debug("views backend: %d masks from %d frames → %d objects", len(masks), len(positions), len(out))
    return ObjectProposals(out, None, "views")
