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
    find_structure_planes,
    floor_height,
    hugs_structure,
    sample_surface,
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
    vertices: np.ndarray, masks: list[np.ndarray], floating: list[bool], max_gap: float = 0.3
) -> list[np.ndarray]:
    """Join every floating component to the nearest other component within `max_gap` (smallest first):
    things rest on something, so a piece that floats — a lamp shade held above its pole by nothing the
    mesh shows, a table top whose legs were not scanned — belongs to its closest neighbour."""
    if len(masks) < 2 or not any(floating):
        return masks
    parent = list(range(len(masks)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    owner = np.concatenate([np.full(m.size, i) for i, m in enumerate(masks)])
    all_idx = np.concatenate(masks)
    for i in np.argsort([m.size for m in masks], kind="stable"):
        if not floating[i]:
            continue
        others = owner != i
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


def _eroded_cells(points2d: np.ndarray, cell: float) -> set[tuple[int, int]]:
    """Grid cells holding points whose 8 neighbours hold points too (the surface minus its rim)."""
    occupied = {tuple(c) for c in np.unique(np.floor(points2d / cell).astype(np.int64), axis=0)}
    ring = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    return {c for c in occupied if all((c[0] + dx, c[1] + dy) in occupied for dx, dy in ring)}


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

    The support is the highest up-facing level of the component with at least `min_support_area` m². It
    splits only when everything above that level (+`band`) forms pieces that each stand inside the
    surface (≥ 95 % of their footprint over its interior: `cell`-sized grid cells whose neighbours all hold
    surface): so a chair's backrest at the edge of its seat, a bed's headboard or a bookshelf's books
    never split off. Vertices in the band that face sideways or down and
    are mesh-connected to a piece (the underside of a monitor's base) go with it.
    """
    pts = mesh.vertices[mask].astype(np.float64)
    height = pts @ up
    upward = normals[mask] @ up > 0.9
    if not upward.any():
        return [mask]
    bins = np.floor(height[upward] / (2 * band)).astype(np.int64)
    level_area = np.bincount(bins - bins.min(), weights=areas[mask][upward])
    big = np.flatnonzero(level_area >= min_support_area)
    if big.size == 0:
        return [mask]
    level = (big[-1] + bins.min() + 0.5) * 2 * band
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
    inner = _eroded_cells(pts[surface] @ basis, cell)
    resting = []
    for piece in pieces:
        top = piece[above[piece]]
        if top.size == 0:
            continue  # the support's own rim
        cells = np.floor(pts[top] @ basis / cell).astype(np.int64)
        inside = np.fromiter((tuple(c) in inner for c in cells), bool, cells.shape[0])
        if inside.mean() < 0.95 or piece.size < min_vertices:
            return [mask]
        resting.append(piece)
    if not resting or sum(p.size for p in resting) > 0.8 * mask.size:
        return [mask]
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
    split_on_top: bool = True,
    samples: int = 20000,
    seed: int = 0,
) -> ObjectProposals:
    """Weight-free objects (see module doc). `up` is the world's up axis (z-up by default); where no floor
    faces that way (another convention, or None), the floor-based steps fall back to contact tests."""
    if mesh.num_vertices == 0:
        return ObjectProposals([], None, "geometric")
    pts = sample_surface(mesh, samples, seed)
    planes = find_structure_planes(
        pts,
        plane_distance,
        min_plane_extent,
        hidden_fraction,
        None if up is None else np.asarray(up),
        seed=seed,
    )
    for p in planes:
        log.debug("plane n=%s d=%.3f: %s", np.round(p.normal, 3), p.offset, p.reason)
    structure = structure_vertices(mesh, planes, plane_distance)
    masks = cluster_vertices(mesh, ~structure, radius, min_vertices, min_extent)
    masks = [m for m in masks if not hugs_structure(mesh.vertices[m], planes, 3 * plane_distance)]
    up_axis = None if up is None else np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    floating = floating_components(mesh.vertices, masks, planes, structure, up_axis, radius, plane_distance)
    masks = merge_floating(mesh.vertices, masks, floating, max_gap)
    if up_axis is not None and split_on_top and floor_height(planes, up_axis) is not None:
        normals, areas = mesh.vertex_normals(), vertex_areas(mesh)
        masks = [
            p for m in masks for p in split_resting(mesh, m, up_axis, normals, areas, radius, min_vertices)
        ]
        masks.sort(key=lambda m: int(m[0]))
    return ObjectProposals(masks, None, "geometric")
