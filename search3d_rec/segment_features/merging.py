"""Semantically informed merging of geometric segments (paper step ⑤b, §6.1 of the reference notes).

Within one object, two segments are *neighbours* when their closest points are less than `max_distance`
apart (0.07 m). Neighbouring segments whose features have a cosine above `threshold` are merged, greedily:

* order: the neighbouring pair with the highest cosine first; equal cosines by (a, b) ascending;
* the merged segment keeps the smaller id `a`; `b`'s vertices join it;
* its neighbours are the union of its parts' neighbours, at the smaller of the two closest distances
  (the closest distance from a union to a third segment is the minimum over the parts), so distances are
  computed once, on the original segments, using all their vertices;
* its feature (`feature_rule`):
  - "member_mean" (default): the mean of the original unit features of all member segments, re-normalised
    (the paper's "average of all contributing features"; independent of the merge order);
  - "vertex_weighted": the vertex-count-weighted sum of the two merged features, re-normalised.

Merging stops when no neighbouring pair has a cosine above the threshold. A zero feature (a segment never
seen in any frame) has cosine 0 with everything, so it is merged only under a negative threshold. During merging segment ids are
the original ids (what `on_merge` sees). At the end the surviving ids are renumbered contiguously in
ascending order of their original id (a merged segment keeps its smallest member's id, so segments stay
numbered object by object and, within an object, by smallest vertex index); the mapping
old → new is `params["merging"]["old_to_new"]` of the returned hierarchy (see `relabel_map`).
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Mesh

log = logging.getLogger("search3d_rec")

FEATURE_RULES = ("member_mean", "vertex_weighted")


@dataclass
class MergeRecord:
    step: int  # 0-based merge counter over the scene
    object_id: int
    a: int  # surviving segment id (the smaller id of the pair)
    b: int  # segment merged into a
    distance: float  # closest-point distance between the two (m)
    cosine: float  # cosine similarity of their features at merge time
    size_a: int  # vertex counts before the merge
    size_b: int
    centroid_a: np.ndarray  # (3,)
    centroid_b: np.ndarray  # (3,)


OnMerge = Callable[[MergeRecord, np.ndarray], None]


def normalize_rows64(x: np.ndarray) -> np.ndarray:
    """Unit rows in float64 (merging accumulates size-weighted sums in double precision)."""
    return normalize_rows(x, dtype=np.float64)


def segment_members(segment_ids: np.ndarray, num_segments: int) -> list[np.ndarray]:
    """Vertex indices of each segment (ascending)."""
    ids = np.asarray(segment_ids)
    order = np.argsort(ids, kind="stable")
    bounds = np.searchsorted(ids[order], np.arange(num_segments + 1))
    return [order[bounds[s] : bounds[s + 1]] for s in range(num_segments)]


def neighbour_pairs(
    vertices: np.ndarray, members: list[np.ndarray], segment_object: np.ndarray, max_distance: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (P, 2) of segments of the same object (a < b) closer than `max_distance`, and their distances.

    Pairs whose bounding boxes (grown by the radius) overlap are tested with one KD-tree per segment:
    the smaller segment's vertices are queried against the larger one's tree.
    """
    pairs: list[tuple[int, int]] = []
    dists: list[float] = []
    trees: dict[int, cKDTree] = {}
    for o in np.unique(segment_object):
        segs = [int(s) for s in np.flatnonzero(segment_object == o) if len(members[s])]
        if len(segs) < 2:
            continue
        pts = [vertices[members[s]].astype(np.float64) for s in segs]
        lo = np.array([p.min(axis=0) for p in pts])
        hi = np.array([p.max(axis=0) for p in pts])
        for i in range(len(segs) - 1):
            gap = np.maximum(lo[i + 1 :] - hi[i], lo[i] - hi[i + 1 :])
            for j in i + 1 + np.flatnonzero(np.all(gap < max_distance, axis=1)):
                small, big = (i, j) if len(pts[i]) <= len(pts[j]) else (j, i)
                if segs[big] not in trees:
                    trees[segs[big]] = cKDTree(pts[big])
                d, _ = trees[segs[big]].query(pts[small], k=1, distance_upper_bound=max_distance)
                dmin = float(d.min())
                if dmin < max_distance:
                    pairs.append((segs[i], segs[j]))
                    dists.append(dmin)
    return np.array(pairs, dtype=np.int64).reshape(-1, 2), np.array(dists, dtype=np.float64)


def cosine_summary(cosines: np.ndarray, threshold: float) -> dict:
    """Distribution of the cosines of the neighbouring pairs before merging (to check the threshold)."""
    c = np.asarray(cosines, dtype=np.float64)
    if c.size == 0:
        return {"count": 0}
    q = np.percentile(c, [0, 5, 25, 50, 75, 95, 100])
    keys = ("min", "p5", "p25", "p50", "p75", "p95", "max")
    out: dict = {"count": int(c.size)}
    out.update({k: round(float(v), 4) for k, v in zip(keys, q, strict=True)})
    out["frac_above_threshold"] = round(float(np.mean(c > threshold)), 4)
    return out


def relabel_map(alive: np.ndarray, root: np.ndarray) -> np.ndarray:
    """old → new segment id: surviving ids renumbered 0.. in ascending order; merged ids map to their root's."""
    new_of_root = np.cumsum(alive) - 1
    return new_of_root[root].astype(np.int32)


def _validate(mesh: Mesh, h: Hierarchy, threshold: float, max_distance: float, feature_rule: str) -> None:
    if h.segment_features is None:
        raise InputError("semantic merging needs segment features; compute them before merging")
    if h.segment_features.shape[0] != h.num_segments:
        raise InputError(
            f"segment features have {h.segment_features.shape[0]} rows for {h.num_segments} segments; "
            "recompute the segment features"
        )
    if h.segment_ids.shape[0] != mesh.num_vertices:
        raise InputError(
            f"hierarchy has {h.segment_ids.shape[0]} vertex labels for a mesh of {mesh.num_vertices} "
            "vertices; build it on this mesh"
        )
    if not np.isfinite(threshold):
        raise InputError(f"merge threshold {threshold} is not a number; pass a cosine such as 0.13")
    if not (np.isfinite(max_distance) and max_distance > 0):
        raise InputError(f"merge distance {max_distance} must be a positive length in metres (e.g. 0.07)")
    if feature_rule not in FEATURE_RULES:
        raise InputError(f"unknown merge feature rule {feature_rule!r}; use one of {', '.join(FEATURE_RULES)}")


def merge_segments(
    mesh: Mesh,
    hierarchy: Hierarchy,
    threshold: float,
    max_distance: float = 0.07,
    feature_rule: str = "member_mean",
    on_merge: OnMerge | None = None,
) -> tuple[Hierarchy, list[MergeRecord]]:
    """Merge neighbouring similar segments (see the module docstring); returns the new hierarchy and the log.

    `on_merge(record, segment_ids_after)` is called after each merge with the per-vertex ids in the
    original numbering (a copy). The returned hierarchy's `params["merging"]` records the choices, the
    neighbour-cosine distribution and `old_to_new`.
    """
    _validate(mesh, hierarchy, threshold, max_distance, feature_rule)
    S = hierarchy.num_segments
    seg_obj = np.asarray(hierarchy.segment_object, dtype=np.int64)
    members = segment_members(hierarchy.segment_ids, S)
    verts = mesh.vertices.astype(np.float64)

    orig = normalize_rows64(hierarchy.segment_features)
    feat = orig.copy()  # current (unit) feature per live segment
    feat_sum = orig.copy()  # sum of the members' original unit features
    size = np.array([len(m) for m in members], dtype=np.int64)
    pos_sum = np.array([verts[m].sum(axis=0) for m in members]).reshape(S, 3)
    parts: list[list[int]] = [[s] for s in range(S)]  # original segments in each live segment
    root = np.arange(S)
    alive = np.ones(S, dtype=bool)
    version = np.zeros(S, dtype=np.int64)

    pairs, dists = neighbour_pairs(verts, members, seg_obj, max_distance)
    neigh: list[dict[int, float]] = [{} for _ in range(S)]
    for (a, b), d in zip(pairs.tolist(), dists.tolist(), strict=True):
        neigh[a][b] = neigh[b][a] = d
    cosines = np.einsum("ij,ij->i", orig[pairs[:, 0]], orig[pairs[:, 1]]) if len(pairs) else np.zeros(0)
    heap = [(-c, a, b, 0, 0) for (a, b), c in zip(pairs.tolist(), cosines.tolist(), strict=True)]
    heapq.heapify(heap)

    labels = np.array(hierarchy.segment_ids, dtype=np.int32, copy=True) if on_merge else None
    records: list[MergeRecord] = []
    while heap:
        neg_c, a, b, va, vb = heapq.heappop(heap)
        if not (alive[a] and alive[b]) or version[a] != va or version[b] != vb:
            continue  # stale entry
        if -neg_c <= threshold:
            break  # the best live pair is not similar enough: nothing else is
        rec = MergeRecord(
            step=len(records),
            object_id=int(seg_obj[a]),
            a=a,
            b=b,
            distance=neigh[a][b],
            cosine=-neg_c,
            size_a=int(size[a]),
            size_b=int(size[b]),
            centroid_a=pos_sum[a] / size[a],
            centroid_b=pos_sum[b] / size[b],
        )
        if feature_rule == "member_mean":
            feat_sum[a] += feat_sum[b]
            feat[a] = normalize_rows64(feat_sum[a][None])[0]
        else:
            feat[a] = normalize_rows64((size[a] * feat[a] + size[b] * feat[b])[None])[0]
        size[a] += size[b]
        pos_sum[a] += pos_sum[b]
        parts[a] += parts[b]
        root[parts[b]] = a
        alive[b] = False
        version[a] += 1
        # adjacency of the union = union of the adjacencies, at the smaller distance
        del neigh[a][b], neigh[b][a]
        for x, d in neigh[b].items():
            del neigh[x][b]
            neigh[a][x] = min(neigh[a].get(x, np.inf), d)
        neigh[b] = {}
        for x, d in neigh[a].items():
            neigh[x][a] = d
            lo, hi = min(a, x), max(a, x)
            heapq.heappush(heap, (-float(feat[a] @ feat[x]), lo, hi, version[lo], version[hi]))
        records.append(rec)
        if on_merge is not None:
            labels[np.concatenate([members[s] for s in parts[b]])] = a
            on_merge(rec, labels.copy())
        parts[b] = []

    old_to_new = relabel_map(alive, root)
    keep = np.flatnonzero(alive)
    seg_ids = np.asarray(hierarchy.segment_ids)
    new_ids = np.where(seg_ids >= 0, old_to_new[np.maximum(seg_ids, 0)], -1).astype(np.int32)
    summary = cosine_summary(cosines, threshold)
    log.info(
        "semantic merging: %d merges, %d -> %d segments; neighbour cosines %s",
        len(records), S, len(keep), summary,
    )
    params = dict(hierarchy.params)
    params["merging"] = {
        "threshold": float(threshold),
        "max_distance": float(max_distance),
        "feature_rule": feature_rule,
        "order": "highest cosine first, ties by (a, b) ascending",
        "proximity": "closest distance over all vertices, per object; union adjacency after a merge",
        "num_segments_before": S,
        "num_segments_after": int(len(keep)),
        "num_merges": len(records),
        "neighbour_cosines": summary,
        "old_to_new": old_to_new.tolist(),
    }
    merged = replace(
        hierarchy,
        segment_ids=new_ids,
        segment_object=np.asarray(hierarchy.segment_object, dtype=np.int32)[keep],
        segment_features=feat[keep].astype(np.float32),
        params=params,
    )
    return merged, records
