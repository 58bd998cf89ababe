"""Which mesh vertices a frame sees, and which frames show each object best (paper step 4, §3.1–3.2, §5.3).

Two visibility tests exist in Search3D and they differ on purpose:

* object test (top-K views for object features): truncated pixel, whole image, |d − z| ≤ 0.2 m absolute;
* segment test (fusion of 2D segment features): rounded pixel, 10 px border cut, |d − z| ≤ 0.25·d relative.

Both add explicit z > 0 and d > 0 tests that the release lacks (§12 #6), and both read depth at the pixel
itself (nearest neighbour, never an interpolated/bicubic value).

`object_views` is the sparse replacement of the release's dense (views × masks × H × W) boolean tensor
(§12 #7): per (frame, object) it keeps only the number of distinct visible pixels and their bounding box.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.scan import Frame, Scan

log = logging.getLogger("search3d_rec")


def sample_positions(n_frames: int, step: int = 5) -> np.ndarray:
    """Scan positions 0, step, 2·step, … (the release uses every 5th frame)."""
    if n_frames < 0 or step < 1:
        raise InputError(f"frame sampling needs n_frames >= 0 and step >= 1 (got {n_frames}, {step})")
    return np.arange(0, n_frames, step, dtype=np.int64)


def project(
    vertices: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinhole projection of world points: (u, v) in pixels (float64) and camera depth z.

    u = (K·X_c)_x / z, v = (K·X_c)_y / z with P = K·[R|t] applied term by term (the same arithmetic as
    the fused per-frame kernel below, so both give identical pixels). Points with z == 0 get u = v = NaN.
    """
    X = np.asarray(vertices, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"vertices must be (N, 3), got {X.shape}")
    P = np.asarray(K, dtype=np.float64) @ np.asarray(world_to_cam, dtype=np.float64)[:3, :]
    x, y, zw = X[:, 0], X[:, 1], X[:, 2]
    px, py, z = (P[r, 0] * x + P[r, 1] * y + P[r, 2] * zw + P[r, 3] for r in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(z != 0, 1.0 / np.where(z != 0, z, 1.0), np.nan)
    return px * inv, py * inv, z


def object_visible(
    u: np.ndarray, v: np.ndarray, z: np.ndarray, depth: np.ndarray, depth_tol: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """Object visibility test (§3.1): returns (indices of visible points, their linear pixel v·W + u).

    Pixel = truncation toward zero as in the release, but the inside test 0 ≤ u < W, 0 ≤ v < H is done on
    the float coordinates, so u ∈ (−1, 0) is *not* folded onto column 0 (release quirk, §12 #6). Explicit
    z > 0 and d > 0 tests (absent in the release). Depth test absolute: |d − z| ≤ depth_tol metres.
    """
    H, W = depth.shape
    inside = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    idx = np.flatnonzero(inside)
    ui = u[idx].astype(np.int64)  # truncation; non-negative here, so equal to floor
    vi = v[idx].astype(np.int64)
    d = depth[vi, ui]
    ok = (d > 0) & (np.abs(d - z[idx]) <= depth_tol)
    return idx[ok], vi[ok] * W + ui[ok]


def segment_visible(
    u: np.ndarray,
    v: np.ndarray,
    z: np.ndarray,
    depth: np.ndarray,
    rel_tol: float = 0.25,
    border: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Segment (fusion) visibility test (§5.3): returns (indices of visible points, linear pixels).

    Pixel = rounded (half to even, like numpy/torch round), inside border ≤ u < W − border and
    border ≤ v < H − border, z > 0, d > 0 and |d − z| ≤ rel_tol·d.
    """
    H, W = depth.shape
    with np.errstate(invalid="ignore"):
        ur = np.rint(u)
        vr = np.rint(v)
        inside = (z > 0) & (ur >= border) & (ur < W - border) & (vr >= border) & (vr < H - border)
    idx = np.flatnonzero(inside)
    ui = ur[idx].astype(np.int64)
    vi = vr[idx].astype(np.int64)
    d = depth[vi, ui]
    ok = (d > 0) & (np.abs(d - z[idx]) <= rel_tol * d)
    return idx[ok], vi[ok] * W + ui[ok]


@numba.njit(cache=True)
def _object_keys(
    vertices: np.ndarray, object_ids: np.ndarray, P: np.ndarray, depth: np.ndarray, depth_tol: float
) -> np.ndarray:
    """Fused `project` + `object_visible` for one frame: object_id·H·W + v·W + u of every visible vertex.

    Same arithmetic as the numpy functions (float64, P = K·[R|t]); one pass, no (N, 3) temporaries.
    """
    H, W = depth.shape
    out = np.empty(vertices.shape[0], dtype=np.int64)
    n = 0
    for i in range(vertices.shape[0]):
        x, y, zw = float(vertices[i, 0]), float(vertices[i, 1]), float(vertices[i, 2])
        px = P[0, 0] * x + P[0, 1] * y + P[0, 2] * zw + P[0, 3]
        py = P[1, 0] * x + P[1, 1] * y + P[1, 2] * zw + P[1, 3]
        z = P[2, 0] * x + P[2, 1] * y + P[2, 2] * zw + P[2, 3]
        if not z > 0:
            continue
        u = px * (1.0 / z)
        v = py * (1.0 / z)
        if not (u >= 0 and u < W and v >= 0 and v < H):
            continue
        ui, vi = int(u), int(v)
        d = depth[vi, ui]
        if d > 0 and abs(d - z) <= depth_tol:
            out[n] = object_ids[i] * (H * W) + vi * W + ui
            n += 1
    return out[:n]


@dataclass
class ObjectViews:
    """Sparse result of the object visibility pass.

    `pixel_counts[f, o]` is the number of distinct pixels of object o visible in frame `positions[f]`.
    `top_views[o]` holds ≤ top_k scan positions ranked by that count (ties: lower position first; views
    with zero pixels skipped); `top_boxes[o]` the matching exclusive pixel boxes (x1, y1, x2, y2) and
    `top_counts[o]` the counts.
    """

    positions: np.ndarray  # (F_used,) int64 scan positions actually read
    pixel_counts: np.ndarray  # (F_used, M) int32
    top_views: list[np.ndarray]  # M × (k,) int64 scan positions
    top_boxes: list[np.ndarray]  # M × (k, 4) int32 x1, y1, x2, y2 (exclusive)
    top_counts: list[np.ndarray]  # M × (k,) int32
    width: int
    height: int
    params: dict

    @property
    def num_objects(self) -> int:
        return int(self.pixel_counts.shape[1])


def frame_object_pixels(
    frame: Frame,
    vertices: np.ndarray,
    object_ids: np.ndarray,
    num_objects: int,
    depth_tol: float = 0.2,
) -> tuple[np.ndarray, np.ndarray]:
    """Distinct visible pixels per object in one frame: (counts (M,) int32, boxes (M, 4) int32).

    `vertices` / `object_ids` should already be restricted to vertices inside an object. Boxes are
    exclusive (x2 = max column + 1); objects not seen get a zero box. Memory O(vertices).
    """
    H, W = frame.depth.shape
    P = np.asarray(frame.K, dtype=np.float64) @ frame.world_to_cam[:3, :]
    keys = _object_keys(vertices, object_ids, P, frame.depth, float(depth_tol))
    keys = np.unique(keys)  # sorted: by object, then pixel
    obj = keys // (H * W)
    pix = keys % (H * W)
    counts = np.bincount(obj, minlength=num_objects).astype(np.int32)
    boxes = np.zeros((num_objects, 4), dtype=np.int32)
    if keys.size:
        starts = np.flatnonzero(np.r_[True, obj[1:] != obj[:-1]])
        ends = np.r_[starts[1:], keys.size] - 1
        col = pix % W
        row = pix // W  # rows are sorted within an object: first/last give min/max
        seen = obj[starts]
        boxes[seen, 0] = np.minimum.reduceat(col, starts)
        boxes[seen, 1] = row[starts]
        boxes[seen, 2] = np.maximum.reduceat(col, starts) + 1
        boxes[seen, 3] = row[ends] + 1
    return counts, boxes


def rank_views(counts: np.ndarray, positions: np.ndarray, top_k: int = 5) -> list[np.ndarray]:
    """Per object (column of `counts` (F, M)), the row indices of its top_k views.

    Ranked by count descending with a stable tie rule (lower scan position first); zero-count views
    skipped. The release uses an unstable sort (§12 #8).
    """
    out = []
    for o in range(counts.shape[1]):
        c = counts[:, o]
        order = np.lexsort((positions, -c.astype(np.int64)))  # last key primary
        order = order[c[order] > 0][:top_k]
        out.append(order.astype(np.int64))
    return out


def _check_object_ids(object_ids: np.ndarray, num_objects: int, n_vertices: int) -> np.ndarray:
    ids = np.asarray(object_ids)
    if ids.shape != (n_vertices,):
        raise InputError(f"object_ids must have one entry per mesh vertex ({n_vertices}), got {ids.shape}")
    if ids.size and (ids.min() < -1 or ids.max() >= num_objects):
        raise InputError(f"object_ids must lie in [-1, {num_objects - 1}], got [{ids.min()}, {ids.max()}]")
    return ids.astype(np.int64)


def read_posed_frames(scan: Scan, positions: np.ndarray):
    """Yield (position, frame) for the readable, posed frames among `positions` (each read once).

    Unreadable frames are skipped and counted by `Scan.iter_frames`; frames without a pose are skipped
    and logged here.
    """
    pos_of = {scan.infos[int(p)].index: int(p) for p in positions}
    unposed = 0
    for frame in scan.iter_frames([int(p) for p in positions]):
        if frame.cam_to_world is None:
            unposed += 1
            continue
        yield pos_of[frame.index], frame
    if unposed:
        log.warning("skipped %d frame(s) without a pose", unposed)


def object_views(
    scan: Scan,
    object_ids: np.ndarray,
    num_objects: int,
    positions: np.ndarray,
    depth_tol: float = 0.2,
    top_k: int = 5,
) -> ObjectViews:
    """One pass over the sampled frames → distinct-pixel counts and the top-K views of every object."""
    if scan.mesh is None:
        raise InputError("object visibility needs a scene mesh")
    if top_k < 1 or depth_tol <= 0:
        raise InputError(f"top_k must be >= 1 and depth_tol > 0 (got {top_k}, {depth_tol})")
    positions = np.asarray(positions, dtype=np.int64).reshape(-1)
    if positions.size and (positions.min() < 0 or positions.max() >= len(scan)):
        raise InputError(f"frame positions must lie in [0, {len(scan) - 1}]")
    ids = _check_object_ids(object_ids, num_objects, scan.mesh.num_vertices)
    keep = np.flatnonzero(ids >= 0)
    verts, ids = scan.mesh.vertices[keep], ids[keep]

    used, counts, boxes = [], [], []
    W = H = 0
    for pos, frame in read_posed_frames(scan, positions):
        H, W = frame.depth.shape
        c, b = frame_object_pixels(frame, verts, ids, num_objects, depth_tol)
        used.append(pos)
        counts.append(c)
        boxes.append(b)
    used_arr = np.asarray(used, dtype=np.int64)
    count_arr = np.stack(counts) if counts else np.zeros((0, num_objects), np.int32)
    box_arr = np.stack(boxes) if boxes else np.zeros((0, num_objects, 4), np.int32)

    ranked = rank_views(count_arr, used_arr, top_k)
    return ObjectViews(
        positions=used_arr,
        pixel_counts=count_arr,
        top_views=[used_arr[r] for r in ranked],
        top_boxes=[box_arr[r, o] for o, r in enumerate(ranked)],
        top_counts=[count_arr[r, o] for o, r in enumerate(ranked)],
        width=int(W),
        height=int(H),
        params={"depth_tol": float(depth_tol), "top_k": int(top_k), "pixel": "trunc", "sparse": True},
    )
