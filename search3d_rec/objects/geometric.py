"""The weight-free geometric object backend: structure removed, connected components, floating pieces joined,
objects resting on another's top surface split off."""

from __future__ import annotations

import logging

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from search3d_rec.objects.planes import (
    Plane,
    PlaneSearch,
    floor_height,
    hugs_structure,
    judge_tilt,
    search_planes,
    structure_vertices,
)
from search3d_rec.objects.proposals import ObjectProposals
from search3d_rec.parts import submesh_faces
from search3d_rec.scan import Mesh

log = logging.getLogger("search3d_rec")


def cluster_vertices(
    mesh: Mesh, keep: np.ndarray, radius: float = 0.03, min_vertices: int = 200, min_extent: float = 0.1
) -> list[np.ndarray]:
    """Connected components of the kept vertices over mesh edges plus pairs closer than `radius`; components
    with fewer than `min_vertices` vertices or a bounding-box diagonal under `min_extent` are dropped."""
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return []
    local = np.full(mesh.num_vertices, -1, dtype=np.int64)
    local[idx] = np.arange(idx.size)
    f = local[mesh.faces.astype(np.int64)]
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = e[(e >= 0).all(axis=1)]
    if radius > 0:
        pairs = cKDTree(mesh.vertices[idx]).query_pairs(radius, output_type="ndarray")
        e = np.concatenate([e, pairs.astype(np.int64)])
    graph = coo_matrix((np.ones(len(e), dtype=np.int8), (e[:, 0], e[:, 1])), shape=(idx.size, idx.size))
    _, comp = connected_components(graph, directed=False)
    order = np.argsort(comp, kind="stable")
    bounds = np.flatnonzero(np.diff(comp[order])) + 1
    masks = []
    for group in np.split(order, bounds):
        if group.size < min_vertices:
            continue
        pts = mesh.vertices[idx[group]]
        if np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)) < min_extent:
            continue
        masks.append(idx[group])  # already sorted: `order` is stable over ascending local ids
    masks.sort(key=lambda m: int(m[0]))
    return masks


def merge_floating(
    vertices: np.ndarray,
    masks: list[np.ndarray],
    floating: list[bool],
    max_gap: float = 0.3,
    up: np.ndarray | None = None,
    below_tolerance: float = 0.05,
) -> list[np.ndarray]:
    """Join every floating component to the nearest other component within `max_gap` (smallest first):
    things rest on something, so a piece that floats — a lamp shade held above its pole by nothing the
    mesh shows — belongs to its closest neighbour. With `up` given, only what lies below the piece's
    bottom (+`below_tolerance`) can hold it: a fused table top that lost its legs stays apart from the
    chair beside it."""
    if len(masks) < 2 or not any(floating):
        return masks
    parent = list(range(len(masks)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    owner = np.concatenate([np.full(m.size, i) for i, m in enumerate(masks)])
    all_idx = np.concatenate(masks)
    height = None if up is None else vertices[all_idx] @ up
    for i in np.argsort([m.size for m in masks], kind="stable"):
        if not floating[i]:
            continue
        others = owner != i
        if height is not None:  # what holds it up lies below it
            others &= height <= float((vertices[masks[i]] @ up).min()) + below_tolerance
        if not others.any():
            continue
        dist, nearest = cKDTree(vertices[all_idx[others]]).query(
            vertices[masks[i]], distance_upper_bound=max_gap
        )
        if np.isfinite(dist).any():
            parent[root(int(i))] = root(int(owner[others][nearest[np.argmin(dist)]]))
    groups: dict[int, list[np.ndarray]] = {}
    for i, m in enumerate(masks):
        groups.setdefault(root(i), []).append(m)
    merged = [np.sort(np.concatenate(g)) for g in groups.values()]
    merged.sort(key=lambda m: int(m[0]))
    return merged


def thin_components(
    vertices: np.ndarray, masks: list[np.ndarray], up: np.ndarray, max_width: float, floor: float | None
) -> list[bool]:
    """Which components are bare posts or panels standing on the floor: under `max_width` across in some
    horizontal direction (principal axes of their footprint). Fusion cuts thin legs and side panels off
    the top they hold up — the joint under a table top is hardly seen — and no piece of furniture is a
    bare post or board. Without a known floor, any thin component counts."""
    e = np.cross(up, np.eye(3)[int(np.argmin(np.abs(up)))])
    e /= np.linalg.norm(e)
    basis = np.stack([e, np.cross(up, e)], axis=1)
    out = []
    for m in masks:
        pts = vertices[m].astype(np.float64)
        flat = pts @ basis
        flat -= flat.mean(axis=0)
        _, _, vt = np.linalg.svd(flat[:: max(1, len(flat) // 2000)], full_matrices=False)
        width = float(np.ptp(flat @ vt.T, axis=0).min())
        grounded = floor is None or float((pts @ up).min()) < floor + max_width
        out.append(width < max_width and grounded)
    return out


def floating_components(
    vertices: np.ndarray,
    masks: list[np.ndarray],
    planes: list[Plane],
    structure: np.ndarray,
    up: np.ndarray | None,
    radius: float,
    distance: float,
) -> list[bool]:
    """Which components rest on nothing. With a known floor (along `up`): those whose lowest point is more
    than 2·`distance` above it (components never touch each other — touching ones are one component).
    Without: those with no structure vertex within `radius`."""
    floor = floor_height(planes, up) if up is not None else None
    if floor is not None:
        return [bool((vertices[m] @ up).min() > floor + 2 * distance) for m in masks]
    if not structure.any():
        return [False] * len(masks)
    tree = cKDTree(vertices[structure])
    return [bool(np.isinf(tree.query(vertices[m], distance_upper_bound=radius)[0]).all()) for m in masks]


def vertex_areas(mesh: Mesh) -> np.ndarray:
    """A third of the area of every incident face, per vertex (m²)."""
    v = mesh.vertices.astype(np.float64)
    f = mesh.faces
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    out = np.zeros(mesh.num_vertices)
    for i in range(3):
        np.add.at(out, f[:, i], area / 3)
    return out


def inside_hull(points2d: np.ndarray, surface2d: np.ndarray, margin: float) -> np.ndarray:
    """Which points lie inside the convex hull of the surface points shrunk by `margin` (metres).

    The hull, not the observed cells: a fused table top has no surface under what stands on it (the
    sensor never saw it), least of all along an edge against the wall."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(surface2d)
    except (QhullError, ValueError):
        return np.zeros(len(points2d), bool)
    # equations: n·x + c <= 0 inside, |n| = 1
    return np.all(points2d @ hull.equations[:, :2].T + hull.equations[:, 2] <= -margin, axis=1)


def support_level(
    height: np.ndarray, area: np.ndarray, min_area: float, band: float
) -> tuple[float, float] | None:
    """(height, half-thickness) of the highest up-facing surface with at least `min_area` m² within
    ±`band`, from a 1 cm histogram: fused surfaces are noisy and straddle fixed bins. The half-thickness
    is twice the spread of the surface's heights, at least `band`."""
    lo = float(height.min())
    bins = np.floor((height - lo) / 0.01).astype(np.int64)
    hist = np.bincount(bins, weights=area)
    half = max(1, int(round(band / 0.01)))
    padded = np.concatenate([[0.0], np.cumsum(np.pad(hist, half))])
    window = padded[2 * half + 1 :] - padded[: -2 * half - 1]  # area within ±half bins of each bin
    peaks = [
        i
        for i in range(len(window))
        if window[i] >= min_area
        and window[i] >= window[max(i - 1, 0)]
        and window[i] >= window[min(i + 1, len(window) - 1)]
    ]
    if not peaks:
        return None
    near = np.abs(bins - peaks[-1]) <= half
    weight = area[near] + 1e-12  # vertices in no face have no area
    level = float(np.average(height[near], weights=weight))
    spread = float(np.sqrt(np.average((height[near] - level) ** 2, weights=weight)))
    return level, min(max(band, 2 * spread), 2 * band)


def split_resting(
    mesh: Mesh,
    mask: np.ndarray,
    up: np.ndarray,
    normals: np.ndarray,
    areas: np.ndarray,
    radius: float = 0.03,
    min_vertices: int = 200,
    min_support_area: float = 0.15,
    band: float = 0.015,
    cell: float = 0.03,
) -> list[np.ndarray]:
    """Split objects standing on the top surface of another (a monitor on a desk) out of one component.

    The support is the highest up-facing level of the component with at least `min_support_area` m²
    (`support_level`). It splits only when every piece of `min_vertices` or more above that level stands
    inside the surface (≥ 95 % of its footprint within the surface's convex hull shrunk by `cell`): so a
    chair's backrest at the edge of its seat, a bed's headboard or a bookshelf's books never split off.
    Smaller pieces inside join their nearest resting piece; smaller ones outside are the support's noisy
    rim. Vertices in the band that face sideways or down and are mesh-connected to a piece (the underside
    of a monitor's base) go with it.
    """
    pts = mesh.vertices[mask].astype(np.float64)
    height = pts @ up
    upward = normals[mask] @ up > 0.9
    if not upward.any():
        return [mask]
    found = support_level(height[upward], areas[mask][upward], min_support_area, band)
    if found is None:
        return [mask]
    level, band = found
    above, near = height > level + band, np.abs(height - level) <= 2 * band
    surface = upward & near
    candidate = above | (near & ~upward)
    if not above.any():
        return [mask]
    sub = Mesh(pts, submesh_faces(mesh.faces, mask, mesh.num_vertices))
    pieces = cluster_vertices(sub, candidate, radius, 1, 0.0)
    e = np.cross(up, np.eye(3)[int(np.argmin(np.abs(up)))])
    e /= np.linalg.norm(e)
    basis = np.stack([e, np.cross(up, e)], axis=1)
    surface2d = pts[surface] @ basis
    resting, crumbs = [], []
    for piece in pieces:
        top = piece[above[piece]]
        if top.size == 0:
            continue  # the support's own rim
        inside = inside_hull(pts[top] @ basis, surface2d, cell).mean() >= 0.95
        if piece.size < min_vertices:
            if inside:
                crumbs.append(piece)
            continue  # a bump of the support's noisy rim stays with it
        if not inside:
            return [mask]
        resting.append(piece)
    if not resting or sum(p.size for p in resting) > 0.8 * mask.size:
        return [mask]
    if crumbs:  # fragments of what stands there (a fused lamp's base rim) join their nearest piece
        resting = merge_floating(pts, resting + crumbs, [False] * len(resting) + [True] * len(crumbs), 0.1)
    taken = np.zeros(mask.size, bool)
    taken[np.concatenate(resting)] = True
    # a piece not standing on the surface (a lamp shade above its pole) joins its nearest piece
    floating = [bool(height[p].min() > level + 3 * band) for p in resting]
    if not all(floating):
        resting = merge_floating(pts, resting, floating, max_gap=np.inf)
    return [mask[~taken]] + [mask[np.sort(p)] for p in resting]


def geometric_objects(
    mesh: Mesh,
    plane_distance: float = 0.03,
    min_plane_extent: float = 1.0,
    hidden_fraction: float = 0.2,
    up: tuple[float, float, float] | None = (0.0, 0.0, 1.0),
    radius: float = 0.03,
    min_vertices: int = 200,
    min_extent: float = 0.1,
    max_gap: float = 0.3,
    thin_width: float = 0.1,
    split_on_top: bool = True,
    samples: int = 20000,
    seed: int = 0,
    plane_search: PlaneSearch | None = None,
) -> ObjectProposals:
    """Weight-free objects (see module doc). `up` is the world's up axis (z-up by default); where no floor
    faces that way (another convention, or None), the floor-based steps fall back to contact tests.
    `plane_search` (e.g. the gravity estimate's) is used instead of sampling and RANSAC again when it was
    made on this mesh with these settings; the result is the same."""
    if mesh.num_vertices == 0:
        return ObjectProposals([], None, "geometric")
    if plane_search is None or not plane_search.serves(mesh, samples, seed, plane_distance, min_plane_extent,
                                                       hidden_fraction):
        plane_search = search_planes(mesh, samples, seed, plane_distance, min_plane_extent, hidden_fraction)
    planes = judge_tilt(plane_search.planes, None if up is None else np.asarray(up))
    for p in planes:
        log.debug("plane n=%s d=%.3f: %s", np.round(p.normal, 3), p.offset, p.reason)
    structure = structure_vertices(mesh, planes, plane_distance)
    masks = cluster_vertices(mesh, ~structure, radius, min_vertices, min_extent)
    masks = [m for m in masks if not hugs_structure(mesh.vertices[m], planes, 3 * plane_distance)]
    up_axis = None if up is None else np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    floating = floating_components(mesh.vertices, masks, planes, structure, up_axis, radius, plane_distance)
    masks = merge_floating(mesh.vertices, masks, floating, max_gap, up_axis)
    if up_axis is not None and thin_width > 0:
        thin = thin_components(mesh.vertices, masks, up_axis, thin_width, floor_height(planes, up_axis))
        masks = merge_floating(mesh.vertices, masks, thin, max_gap)
    if up_axis is not None and split_on_top and floor_height(planes, up_axis) is not None:
        normals, areas = mesh.vertex_normals(), vertex_areas(mesh)
        masks = [
            p for m in masks for p in split_resting(mesh, m, up_axis, normals, areas, radius, min_vertices)
        ]
        masks.sort(key=lambda m: int(m[0]))
    return ObjectProposals(masks, None, "geometric")
