"""Geometric part segments (paper step 3): Felzenszwalb graph segmentation with ScanNet Segmentator semantics.

A port of the algorithm described for ScanNet's `segmentator.cpp` (normals as a running mean of unit face
normals, three directed edges per face, convexity-aware weights, union by rank with the threshold update
τ = w + k/size, one small-segment merge pass). Search3D runs it per object with k = 0.05 and ≥ 100 vertices
and then dissolves segments under 30 vertices into the nearest kept segment. All geometry is float32, like
the C++, and vertex normals and edge weights are bit-identical to the tool's (tests/test_parts.py checks
them against plain scalar versions of its rules). The one deliberate difference is the order of edges of
equal weight: ours is the edge order (deterministic), the tool's unstable sort leaves it unspecified. The
kernels are compiled with numba: one pass over the faces gives every edge's weight as a sort key with its
endpoints, a radix sort (`search3d_rec.radix`) carries the endpoints along so that the union-find
(`search3d_rec.union_find`) streams; the edge pass and the sort use numba's threads (same result on any
number of them), the normals and the union-find are sequential by nature.
"""

from __future__ import annotations

import json
from pathlib import Path

import numba
import numpy as np
from scipy.spatial import cKDTree

import search3d_rec.numba_threads  # noqa: F401  (a thread-safe layer; see the module)
from search3d_rec.atomic import atomic_output
from search3d_rec.errors import InputError
from search3d_rec.radix import (
    BUCKETS,
    PASSES,
    chunk_bounds,
    count_digits,
    order_key,
    sort_keyed_edges,
)
from search3d_rec.scan import Mesh
from search3d_rec.union_find import felzenszwalb as _felzenszwalb
from search3d_rec.union_find import relabel_dense

SCANNET_K = 0.01
SCANNET_MIN_VERTICES = 20
SEARCH3D_K = 0.05
SEARCH3D_MIN_VERTICES = 100
SEARCH3D_CLEANUP_MIN = 30


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) float32 vertex normals by the Segmentator's rule (`_blend_normals`), in numpy's memory."""
    normals = np.zeros((vertices.shape[0], 3), dtype=np.float32)
    _blend_normals(vertices, faces, normals, np.zeros(vertices.shape[0], dtype=np.int32))
    return normals


@numba.njit(cache=True, error_model="numpy")  # 0/0 gives NaN, as in C++
def _blend_normals(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, counts: np.ndarray) -> None:
    """Running (unweighted) mean of the unit normals of each vertex's faces, in face order, not re-normalised.

    Blended exactly as the Segmentator does, in float32: t = 1/(count+1), n = t·n_f + (1 − t)·n (a lerp;
    `n += (n_f − n)/(count+1)` is the same mean but rounds differently at 12–25 % of the vertices).
    A zero-area face has a NaN normal (0/0, as in the C++), which poisons its vertices' normals; the edge
    weights of such vertices become NaN and are handled in `_edge_weights_kernel`.
    """
    one = np.float32(1.0)
    for f in range(faces.shape[0]):
        i1, i2, i3 = faces[f, 0], faces[f, 1], faces[f, 2]
        ax = vertices[i2, 0] - vertices[i1, 0]
        ay = vertices[i2, 1] - vertices[i1, 1]
        az = vertices[i2, 2] - vertices[i1, 2]
        bx = vertices[i3, 0] - vertices[i1, 0]
        by = vertices[i3, 1] - vertices[i1, 1]
        bz = vertices[i3, 2] - vertices[i1, 2]
        cx = np.float32(ay * bz - az * by)
        cy = np.float32(az * bx - ax * bz)
        cz = np.float32(ax * by - ay * bx)
        norm = np.float32(np.sqrt(cx * cx + cy * cy + cz * cz))
        cx, cy, cz = cx / norm, cy / norm, cz / norm
        for v in (i1, i2, i3):
            t = one / np.float32(counts[v] + 1)
            s = one - t
            normals[v, 0] = t * cx + s * normals[v, 0]
            normals[v, 1] = t * cy + s * normals[v, 1]
            normals[v, 2] = t * cz + s * normals[v, 2]
            counts[v] += 1


def face_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The three directed edges of every face, (i1→i2), (i1→i3), (i3→i2); duplicates kept (3·F edges)."""
    faces = np.asarray(faces, dtype=np.int64)
    a = np.stack([faces[:, 0], faces[:, 0], faces[:, 2]], axis=1).reshape(-1)
    b = np.stack([faces[:, 1], faces[:, 2], faces[:, 1]], axis=1).reshape(-1)
    return a, b


def edge_weights(vertices: np.ndarray, normals: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """w = 1 − n_a·n_b, squared when the edge is convex (n_b·d > 0, d the unit direction a→b); float32.
    (The readable reference; `segment_mesh` uses the compiled `_edge_weights_kernel`, tested equal.)

    NaN weights (degenerate faces, duplicate vertex positions) are set to +inf: in the C++ every comparison
    with NaN is false, so such edges never join in the main pass; as +inf they sort last, never pass the
    threshold test, and can still join in the small-segment pass — a defined version of the same behaviour.
    """
    na = normals[a]
    nb = normals[b]
    d = vertices[b] - vertices[a]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / np.linalg.norm(d, axis=1, keepdims=True).astype(np.float32)
        w = (np.float32(1.0) - np.einsum("ij,ij->i", na, nb)).astype(np.float32)
        convex = np.einsum("ij,ij->i", nb, d) > 0
    w[convex] = w[convex] * w[convex]
    w[np.isnan(w)] = np.inf
    return w


# Edge j of a face (i1, i2, i3): (i1→i2), (i1→i3), (i3→i2), as columns of the face row.
_EDGE_FROM = np.array([0, 0, 2])
_EDGE_TO = np.array([1, 2, 1])


@numba.njit(cache=True, error_model="numpy")
def _edge_weight(vertices: np.ndarray, normals: np.ndarray, a: int, b: int) -> np.float32:
    """The weight of edge a→b, exactly as `edge_weights` defines it (NaN → +inf)."""
    dx = vertices[b, 0] - vertices[a, 0]
    dy = vertices[b, 1] - vertices[a, 1]
    dz = vertices[b, 2] - vertices[a, 2]
    length = np.float32(np.sqrt(dx * dx + dy * dy + dz * dz))
    dx, dy, dz = dx / length, dy / length, dz / length  # unit direction first, as the tool does
    dot = normals[a, 0] * normals[b, 0] + normals[a, 1] * normals[b, 1] + normals[a, 2] * normals[b, 2]
    weight = np.float32(1.0) - dot
    convex = normals[b, 0] * dx + normals[b, 1] * dy + normals[b, 2] * dz
    if convex > 0:
        weight = weight * weight
    return np.float32(np.inf) if np.isnan(weight) else weight


@numba.njit(cache=True, error_model="numpy")
def _edge_key(vertices: np.ndarray, normals: np.ndarray, a: int, b: int) -> np.uint32:
    """`radix.order_key` of the weight of edge a→b."""
    return order_key(np.float32(_edge_weight(vertices, normals, a, b)).view(np.uint32))


@numba.njit(cache=True, error_model="numpy", parallel=True)
def _edge_weights_kernel(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Compiled `edge_weights` over all 3·F face edges (edge 3·f + j is edge j of face f)."""
    w = np.empty(3 * faces.shape[0], dtype=np.float32)
    for f in numba.prange(faces.shape[0]):
        for j in range(3):
            w[3 * f + j] = _edge_weight(vertices, normals, faces[f, _EDGE_FROM[j]], faces[f, _EDGE_TO[j]])
    return w


@numba.njit(cache=True, error_model="numpy", parallel=True)
def _keyed_edges(
    vertices: np.ndarray,
    normals: np.ndarray,
    faces: np.ndarray,
    bounds: np.ndarray,
    keys: np.ndarray,
    ends: np.ndarray,
) -> np.ndarray:
    """Fill keys with the sort keys of the face-edge weights (`radix.order_key`) and ends with their
    endpoints packed a << 32 | b, and return the digit histograms of each slice of faces between `bounds`:
    the input of `radix.sort_keyed_edges` (edge bounds 3·bounds), in one pass over the faces."""
    chunks = bounds.shape[0] - 1
    hist = np.zeros((chunks, PASSES, BUCKETS), dtype=np.int64)
    for c in numba.prange(chunks):
        for f in range(bounds[c], bounds[c + 1]):
            for j in range(3):
                a = faces[f, _EDGE_FROM[j]]
                b = faces[f, _EDGE_TO[j]]
                key = _edge_key(vertices, normals, a, b)
                keys[3 * f + j] = key
                ends[3 * f + j] = (np.int64(a) << 32) | np.int64(b)
                count_digits(hist, c, key)
    return hist


def sort_edges(w: np.ndarray) -> np.ndarray:
    """Edge order by ascending weight, ties by edge index (a stable sort, computed as one sort of unique
    64-bit keys: the float32 bits made order-preserving, then the index). The readable definition of the
    order `_sorted_edges` produces."""
    bits = np.ascontiguousarray(w, dtype=np.float32).view(np.uint32).astype(np.uint64)
    negative = (bits >> np.uint64(31)) == 1
    bits = np.where(negative, ~bits & np.uint64(0xFFFFFFFF), bits | np.uint64(0x80000000))
    keys = (bits << np.uint64(32)) | np.arange(w.shape[0], dtype=np.uint64)
    return (np.sort(keys) & np.uint64(0xFFFFFFFF)).astype(np.int64)


_PARALLEL_FACES = 50_000  # smaller meshes (most single objects) gain nothing from a second thread
_INDEX_TYPES = (np.dtype(np.int32), np.dtype(np.int64))  # kernels compiled for both; else → int64


def _sorted_edges(
    vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, chunks: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, w) of all face edges sorted by w, ties in edge order 3·f + j — the order of `sort_edges` —
    as contiguous arrays, so the union-find passes stream instead of jumping to `faces[e // 3]` and `w[e]`
    in sorted order (a cache miss per edge on large meshes). Weights, keys, endpoints and digit counts
    come from one pass over the faces; `chunks` slices of faces are processed in parallel (same result).
    The buffers are numpy's (which asks the kernel for huge pages), so fresh memory costs fewer faults."""
    m = 3 * faces.shape[0]
    keys, keys2 = np.empty(m, dtype=np.uint32), np.empty(m, dtype=np.uint32)
    ends, ends2 = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    bounds = chunk_bounds(faces.shape[0], max(1, min(chunks, faces.shape[0])))
    hist = _keyed_edges(vertices, normals, faces, bounds, keys, ends)
    return sort_keyed_edges(keys, ends, keys2, ends2, hist, 3 * bounds)


def relabel_by_first_vertex(roots: np.ndarray) -> np.ndarray:
    """Contiguous labels 0..S-1, numbered in order of each segment's smallest vertex index (stable ids)."""
    roots = np.asarray(roots).reshape(-1)
    if roots.size == 0:
        return np.zeros(0, dtype=np.int32)
    low, high = int(roots.min()), int(roots.max())
    if low >= 0 and high < 4 * roots.size + 1024:  # dense ids (roots are vertex ids): one linear pass
        dense = np.ascontiguousarray(roots if roots.dtype in _INDEX_TYPES else roots.astype(np.int64))
        out = np.empty(roots.shape[0], dtype=np.int32)
        relabel_dense(dense, np.full(high + 1, -1, dtype=np.int32), out)
        return out
    _, first, inverse = np.unique(roots, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    return rank[inverse.reshape(-1)].astype(np.int32)


def segment_mesh(
    vertices: np.ndarray, faces: np.ndarray, k: float = SCANNET_K, min_vertices: int = SCANNET_MIN_VERTICES
) -> np.ndarray:
    """Felzenszwalb segmentation of a triangle mesh → (N,) int32 labels 0..S-1 (Segmentator semantics).

    Normals and edge weights are bit-identical to the Segmentator's. Edges of equal weight (coplanar faces
    give w = 0 exactly, so ties are common) are taken in edge order 3·f + j: a deterministic tie rule,
    where the C++ `std::sort` is unstable and its order among ties is unspecified, so the two partitions can
    differ where ties meet a threshold. Vertices in no face stay singleton segments.
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    faces = np.asarray(faces)
    faces = np.ascontiguousarray(faces, dtype=faces.dtype if faces.dtype in _INDEX_TYPES else np.int64)
    faces = faces.reshape(-1, 3)
    n = vertices.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int32)
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        raise InputError(f"mesh faces index vertices outside 0..{n - 1}; fix the mesh's face array")
    if k <= 0:
        raise InputError(f"segmentation threshold k must be > 0 (got {k}); pass e.g. k=0.05")
    normals = _vertex_normals(vertices, faces)
    chunks = numba.get_num_threads() if faces.shape[0] >= _PARALLEL_FACES else 1
    ea, eb, ws = _sorted_edges(vertices, normals, faces, chunks)
    roots = _felzenszwalb(n, ea, eb, ws, float(k), int(min_vertices))
    return relabel_by_first_vertex(roots)


@numba.njit(cache=True)
def _submesh_faces_kernel(faces: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Faces with all three vertices mapped (local ≥ 0), re-indexed; one pass over the scene's faces."""
    keep = np.zeros(faces.shape[0], dtype=np.bool_)
    count = 0
    for f in range(faces.shape[0]):
        if local[faces[f, 0]] >= 0 and local[faces[f, 1]] >= 0 and local[faces[f, 2]] >= 0:
            keep[f] = True
            count += 1
    out = np.empty((count, 3), dtype=np.int64)
    i = 0
    for f in range(faces.shape[0]):
        if keep[f]:
            for j in range(3):
                out[i, j] = local[faces[f, j]]
            i += 1
    return out


def submesh_faces(faces: np.ndarray, vertex_indices: np.ndarray, num_vertices: int) -> np.ndarray:
    """Faces whose three vertices are all in `vertex_indices` (sorted), re-indexed into that subset."""
    local = np.full(num_vertices, -1, dtype=np.int64)
    local[vertex_indices] = np.arange(vertex_indices.shape[0])
    return _submesh_faces_kernel(np.ascontiguousarray(faces), local)


def absorb_small_segments(points: np.ndarray, labels: np.ndarray, min_size: int) -> np.ndarray:
    """Dissolve segments under `min_size` vertices: each vertex takes the label of the nearest (Euclidean)
    vertex of a kept segment; relabel contiguously. No kept segment → one segment (label 0 everywhere)."""
    if labels.size == 0:
        return labels.astype(np.int32)
    counts = np.bincount(labels)
    kept = counts[labels] >= min_size
    if not kept.any():
        # The release drops such an object from its segment tree; we keep it whole as one segment.
        return np.zeros(labels.shape[0], dtype=np.int32)
    out = labels.copy()
    if not kept.all():
        _, nearest = cKDTree(points[kept]).query(points[~kept], k=1)
        out[~kept] = labels[kept][nearest]
    return relabel_by_first_vertex(out)


def segment_object_stages(
    mesh: Mesh,
    vertex_indices: np.ndarray,
    k: float = SEARCH3D_K,
    min_vertices: int = SEARCH3D_MIN_VERTICES,
    cleanup_min: int = SEARCH3D_CLEANUP_MIN,
) -> tuple[np.ndarray, np.ndarray]:
    """(labels after clean-up, labels before clean-up) for one object, both aligned with sorted indices."""
    idx = np.unique(np.asarray(vertex_indices, dtype=np.int64))
    if idx.size and (idx[0] < 0 or idx[-1] >= mesh.num_vertices):
        raise InputError(f"object vertex indices fall outside the mesh's {mesh.num_vertices} vertices")
    sub_faces = submesh_faces(mesh.faces, idx, mesh.num_vertices)
    points = mesh.vertices[idx]
    raw = segment_mesh(points, sub_faces, k, min_vertices)
    return absorb_small_segments(points, raw, cleanup_min), raw


def segment_object(
    mesh: Mesh,
    vertex_indices: np.ndarray,
    k: float = SEARCH3D_K,
    min_vertices: int = SEARCH3D_MIN_VERTICES,
    cleanup_min: int = SEARCH3D_CLEANUP_MIN,
) -> np.ndarray:
    """Segments of one object (Search3D step 3): Felzenszwalb on the sub-mesh of faces wholly inside the
    object, then the < `cleanup_min` clean-up. Returns (len(vertex_indices),) labels for the sorted indices."""
    return segment_object_stages(mesh, vertex_indices, k, min_vertices, cleanup_min)[0]


def scene_superpoints(
    mesh: Mesh, k: float = SCANNET_K, min_vertices: int = SCANNET_MIN_VERTICES
) -> np.ndarray:
    """Whole-scene superpoints with ScanNet's defaults (k = 0.01, ≥ 20 vertices)."""
    return segment_mesh(mesh.vertices, mesh.faces, k, min_vertices)


def write_segs_json(
    path: str | Path,
    labels: np.ndarray,
    scene_id: str,
    k: float = SCANNET_K,
    min_vertices: int = SCANNET_MIN_VERTICES,
) -> Path:
    """Write ScanNet's `.segs.json` (params{kThresh, segMinVerts}, sceneId, segIndices), atomically.

    segIndices hold our contiguous labels rather than the C++ root vertex ids; both identify the same
    partition, which is all that readers of these files use.
    """
    path = Path(path)
    doc = {
        "params": {"kThresh": float(k), "segMinVerts": int(min_vertices)},
        "sceneId": scene_id,
        "segIndices": [int(x) for x in np.asarray(labels).reshape(-1)],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path, "w") as fh:
        json.dump(doc, fh)
    return path
