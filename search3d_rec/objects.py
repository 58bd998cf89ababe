"""Class-agnostic object proposals (paper step 2): non-overlapping vertex masks from one of three backends.

* ``geometric`` (default, no weights): remove the structural planes that bound the scene (floor, walls,
  ceiling), split what is left into instances by connectivity (mesh edges plus a small radius), join
  floating pieces to their nearest neighbour and split objects standing on another's top surface.
* ``masks:PATH``: precomputed masks in the Mask3D / OpenMask3D / Search3D convention, a boolean
  (N_vertices, M) array in a ``.pt``, ``.npy`` or ``.npz`` file, optionally with scores.
* ``gt``: the scan's ground-truth object instances (oracle experiments, tests).

Every backend returns the same `ObjectProposals`: sorted vertex-index masks that do not overlap.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from search3d_rec.errors import InputError
from search3d_rec.parts import submesh_faces
from search3d_rec.scan import GroundTruth, Mesh

log = logging.getLogger("search3d_rec")

BACKENDS = "geometric | masks:PATH | gt"


@dataclass
class ObjectProposals:
    """Object masks as sorted vertex indices (non-overlapping), optional confidences, and their origin."""

    masks: list[np.ndarray]
    scores: np.ndarray | None
    backend: str

    def __len__(self) -> int:
        return len(self.masks)

    def labels(self, num_vertices: int) -> np.ndarray:
        """Per-vertex object id (−1 where no object)."""
        out = np.full(num_vertices, -1, dtype=np.int32)
        for i, m in enumerate(self.masks):
            out[m] = i
        return out


def propose_objects(
    mesh: Mesh, backend: str = "geometric", gt: GroundTruth | None = None, **params
) -> ObjectProposals:
    """Class-agnostic object masks for `mesh` from the named backend (see module docstring)."""
    if backend == "geometric":
        return geometric_objects(mesh, **params)
    if backend.startswith("masks:"):
        return load_mask_file(backend[len("masks:") :], mesh.num_vertices, **params)
    if backend == "gt":
        if gt is None:
            raise InputError(
                "object backend 'gt' needs ground truth, and this scan has none; use 'geometric'"
            )
        return gt_objects(gt, mesh.num_vertices, **params)
    raise InputError(f"unknown object backend {backend!r}; choose one of: {BACKENDS}")


# ---------------------------------------------------------------------------------------------- gt


def gt_objects(gt: GroundTruth, num_vertices: int, min_vertices: int = 1) -> ObjectProposals:
    """One mask per ground-truth object instance (ascending id); structure (−1) belongs to none."""
    inst = np.asarray(gt.object_instance)
    if inst.shape[0] != num_vertices:
        raise InputError(
            f"ground truth has {inst.shape[0]} vertices but the mesh has {num_vertices}; use the matching mesh"
        )
    masks = [np.flatnonzero(inst == i) for i in np.unique(inst[inst >= 0])]
    return ObjectProposals([m for m in masks if m.size >= min_vertices], None, "gt")


# ----------------------------------------------------------------------------------------- masks:PATH


def _read_mask_arrays(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(masks, scores or None) from a .pt/.pth, .npy or .npz file."""
    suffix = path.suffix.lower()
    if suffix in (".pt", ".pth"):
        import torch

        obj = torch.load(path, map_location="cpu", weights_only=True)
    elif suffix == ".npy":
        obj = np.load(path, allow_pickle=False)
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            obj = {k: z[k] for k in z.files}
    else:
        raise InputError(f"mask file {path} has an unknown type; give a .pt, .npy or .npz file")

    def as_np(x) -> np.ndarray:
        return x.numpy() if hasattr(x, "numpy") else np.asarray(x)

    scores = None
    if isinstance(obj, dict):
        arrays = {k: v for k, v in obj.items() if hasattr(v, "shape")}
        mask_key = next((k for k in ("masks", "pred_masks", "mask") if k in arrays), None)
        if mask_key is None and len(arrays) == 1:
            mask_key = next(iter(arrays))
        if mask_key is None:
            raise InputError(f"mask file {path} holds {sorted(arrays)}; store the (N, M) array as 'masks'")
        score_key = next((k for k in ("scores", "pred_scores", "confidences") if k in arrays), None)
        masks = as_np(arrays[mask_key])
        scores = as_np(arrays[score_key]) if score_key else None
    elif isinstance(obj, (tuple, list)) and len(obj) == 2:
        masks, scores = as_np(obj[0]), as_np(obj[1])
    else:
        masks = as_np(obj)
    return masks, scores


def load_mask_file(path: str | Path, num_vertices: int, min_vertices: int = 1) -> ObjectProposals:
    """Precomputed (N_vertices, M) masks; overlaps resolved by `resolve_overlaps`.

    A (M, N_vertices) array is accepted too (transposed) when only that reading matches the mesh.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mask file {path} does not exist; pass masks:PATH with a .pt/.npy/.npz file")
    masks, scores = _read_mask_arrays(path)
    if masks.ndim == 1:
        masks = masks[:, None]
    if masks.ndim != 2:
        raise InputError(f"mask file {path} holds a {masks.ndim}-D array; expected (N_vertices, M) booleans")
    if masks.shape[0] != num_vertices and masks.shape[1] == num_vertices:
        masks = masks.T
    if masks.shape[0] != num_vertices:
        raise InputError(
            f"mask file {path} has masks over {masks.shape[0]} vertices but the mesh has {num_vertices}; "
            "use the mesh the masks were predicted on"
        )
    masks = masks.astype(bool)
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float32).reshape(-1)
        if scores.shape[0] != masks.shape[1]:
            log.warning("ignoring %d scores for %d masks in %s", scores.shape[0], masks.shape[1], path)
            scores = None
    kept, kept_scores = resolve_overlaps(masks, scores, min_vertices)
    return ObjectProposals(kept, kept_scores, f"masks:{path}")


def resolve_overlaps(
    masks: np.ndarray, scores: np.ndarray | None = None, min_vertices: int = 1
) -> tuple[list[np.ndarray], np.ndarray | None]:
    """Make (N, M) boolean masks disjoint; return index masks (file order) and their scores.

    Tie rule: a vertex claimed by several masks goes to the mask with the higher score; with equal or no
    scores, to the smaller mask (the more specific object, as when masks are painted large-to-small), and
    then to the earlier mask. Masks left with fewer than `min_vertices` vertices are dropped.
    """
    n, m = masks.shape
    sizes = masks.sum(axis=0)
    s = np.zeros(m) if scores is None else np.asarray(scores, dtype=np.float64)
    priority = np.lexsort((np.arange(m), sizes, -s))  # best first
    owner = np.full(n, -1, dtype=np.int64)
    for j in priority[::-1]:  # worst first, so the best mask paints last and wins
        owner[masks[:, j]] = j
    kept = [j for j in range(m) if np.count_nonzero(owner == j) >= max(1, min_vertices)]
    out = [np.flatnonzero(owner == j) for j in kept]
    return out, (None if scores is None else np.asarray(scores, dtype=np.float32)[kept])


# ------------------------------------------------------------------------------------------ geometric


@dataclass
class Plane:
    """A plane n·x + d = 0 with unit n, and whether it was kept as structure."""

    normal: np.ndarray
    offset: float
    structural: bool
    reason: str


def sample_surface(mesh: Mesh, count: int, seed: int = 0) -> np.ndarray:
    """`count` points spread uniformly by area over the faces (plane finding must not depend on how
    densely a surface is tessellated: a wall may be two triangles)."""
    v = mesh.vertices.astype(np.float64)
    f = mesh.faces
    if f.shape[0] == 0:
        return v.copy()
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if area.sum() <= 0:
        return v.copy()
    rng = np.random.default_rng(seed)
    idx = rng.choice(f.shape[0], size=count, p=area / area.sum())
    r1 = np.sqrt(rng.random(count))[:, None]
    r2 = rng.random(count)[:, None]
    return (1 - r1) * a[idx] + r1 * (1 - r2) * b[idx] + r1 * r2 * c[idx]


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points: (unit normal, offset)."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    n = vt[2]
    return n, float(-n @ centre)


def _plane_extent(points: np.ndarray, normal: np.ndarray) -> tuple[float, float]:
    """Extents (5–95 % range) of points along the two principal in-plane directions."""
    centred = points - points.mean(axis=0)
    centred = centred - np.outer(centred @ normal, normal)
    _, _, vt = np.linalg.svd(centred[:: max(1, len(centred) // 5000)], full_matrices=False)
    ext = [np.subtract(*np.percentile(centred @ vt[i], [95, 5])) for i in (0, 1)]
    return float(ext[0]), float(ext[1])


def hidden_behind(
    points: np.ndarray, on_plane: np.ndarray, behind: np.ndarray, normal: np.ndarray, cell: float = 0.25
) -> int:
    """How many `behind` points lie behind the plane's own surface: their projection falls in an in-plane
    cell (of `cell` metres) that holds `on_plane` points. Points seen through a hole (a window) do not."""
    if not on_plane.any() or not behind.any():
        return 0
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    basis = np.stack([u, v], axis=1)

    def keys(p: np.ndarray) -> np.ndarray:
        c = np.floor(p @ basis / cell).astype(np.int64)
        return c[:, 0] * 1_000_003 + c[:, 1]

    return int(np.count_nonzero(np.isin(keys(points[behind]), np.unique(keys(points[on_plane])))))


def find_structure_planes(
    points: np.ndarray,
    distance: float = 0.03,
    min_extent: float = 1.0,
    hidden_fraction: float = 0.2,
    up: np.ndarray | None = None,
    max_angle_deg: float = 15.0,
    max_planes: int = 12,
    min_inlier_fraction: float = 0.02,
    seed: int = 0,
) -> list[Plane]:
    """Planes found by iterative Open3D RANSAC, each judged as structure or not.

    Points are surface samples (uniform by area). A plane is structure when it (1) spans at least
    `min_extent` metres one way and half that the other (a scan often sees only the lower metre of a
    wall), (2) hides nothing: the surface found more than
    2·`distance` behind it, where the plane itself has surface, is under `hidden_fraction` of the plane's
    own samples — and (3) when `up` is given, is horizontal or vertical within `max_angle_deg`. Test (2)
    keeps table tops and shelves (the floor and legs lie under them) while accepting a wall with a window
    (what is seen through the hole is not behind the wall's surface). "Behind" is the side with fewer points.
    """
    import open3d as o3d

    o3d.utility.random.seed(seed)
    remaining = np.arange(points.shape[0])
    planes: list[Plane] = []
    for _ in range(max_planes):
        if remaining.size < max(3, min_inlier_fraction * points.shape[0]):
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[remaining]))
        _, inl = pcd.segment_plane(distance, 3, 1000)
        inl = remaining[np.asarray(inl, dtype=np.int64)]
        if inl.size < min_inlier_fraction * points.shape[0]:
            break
        normal, offset = _fit_plane(points[inl])
        dist = points @ normal + offset
        on_plane = np.abs(dist) <= distance
        inl = np.flatnonzero(on_plane)
        inl = np.intersect1d(inl, remaining, assume_unique=True)
        if np.count_nonzero(dist > 2 * distance) < np.count_nonzero(dist < -2 * distance):
            normal, offset, dist = -normal, -offset, -dist  # orient the normal into the scene
        hidden = hidden_behind(points, on_plane, dist < -2 * distance, normal)
        extent = _plane_extent(points[inl], normal) if inl.size >= 3 else (0.0, 0.0)
        reason = ""
        if max(extent) < min_extent or min(extent) < min_extent / 2:
            reason = f"small ({extent[0]:.2f}×{extent[1]:.2f} m)"
        elif hidden > hidden_fraction * np.count_nonzero(on_plane):
            reason = f"inside the scene (hides {hidden / np.count_nonzero(on_plane):.0%} of its area)"
        elif up is not None:
            cosang = abs(float(normal @ (np.asarray(up) / np.linalg.norm(up))))
            if not (
                cosang >= np.cos(np.radians(max_angle_deg)) or cosang <= np.sin(np.radians(max_angle_deg))
            ):
                reason = "tilted"
        planes.append(Plane(normal, offset, not reason, reason or "structure"))
        remaining = np.setdiff1d(remaining, inl, assume_unique=True)
    return planes


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """Area-weighted vertex normals from the face winding, unit length (zero for vertices in no face)."""
    v = mesh.vertices.astype(np.float64)
    f = mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for i in range(3):
        np.add.at(n, f[:, i], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def structure_vertices(
    mesh: Mesh, planes: list[Plane], distance: float = 0.03, min_facing: float = 0.5
) -> np.ndarray:
    """Vertices of the structural planes: within `distance` of one and facing the way the plane's own
    surface faces (normal·n beyond `min_facing`, or no normal), or beyond one (outside the room).

    The facing test keeps the back of a cabinet standing against a wall and the underside of a box on the
    floor: they lie on the plane but face the other way. The plane's facing is read from the majority of
    its near vertices, so it works whichever way the mesh winds its walls.
    """
    out = np.zeros(mesh.num_vertices, dtype=bool)
    v = mesh.vertices.astype(np.float64)
    normals = vertex_normals(mesh)
    no_normal = ~normals.any(axis=1)
    for p in planes:
        if not p.structural:
            continue
        dist = v @ p.normal + p.offset
        near = np.abs(dist) <= distance
        along = normals @ p.normal
        sign = 1.0 if np.median(along[near & ~no_normal]) >= 0 else -1.0 if near.any() else 1.0
        facing = (sign * along > min_facing) | no_normal
        out |= (dist < -distance) | (near & facing)
    return out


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


def hugs_structure(vertices: np.ndarray, planes: list[Plane], distance: float) -> bool:
    """True when all points lie within `distance` of one structural plane: a noisy patch of wall or floor
    that plane fitting left behind, not an object."""
    v = vertices.astype(np.float64)
    return any(p.structural and np.abs(v @ p.normal + p.offset).max() <= distance for p in planes)


def floor_height(planes: list[Plane], up: np.ndarray, max_angle_deg: float = 15.0) -> float | None:
    """Height (along `up`) of the lowest structural plane that faces up, or None if there is none."""
    heights = [
        -p.offset for p in planes if p.structural and p.normal @ up >= np.cos(np.radians(max_angle_deg))
    ]
    return min(heights) if heights else None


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
        normals, areas = vertex_normals(mesh), vertex_areas(mesh)
        masks = [
            p for m in masks for p in split_resting(mesh, m, up_axis, normals, areas, radius, min_vertices)
        ]
        masks.sort(key=lambda m: int(m[0]))
    return ObjectProposals(masks, None, "geometric")


# ------------------------------------------------------------------------------------------ quality


def iou_matrix(gt_ids: np.ndarray, pred_ids: np.ndarray) -> np.ndarray:
    """(G, P) IoU between per-vertex GT instance ids and predicted ids (−1 = none in both)."""
    g = gt_ids.max() + 1
    p = pred_ids.max() + 1
    both = (gt_ids >= 0) & (pred_ids >= 0)
    inter = np.zeros((g, p))
    np.add.at(inter, (gt_ids[both], pred_ids[both]), 1)
    gs = np.bincount(gt_ids[gt_ids >= 0], minlength=g)[:, None]
    ps = np.bincount(pred_ids[pred_ids >= 0], minlength=p)[None, :]
    return inter / np.maximum(gs + ps - inter, 1)


def object_scores(
    gt_instance: np.ndarray, props: ObjectProposals, threshold: float = 0.5
) -> tuple[float, float]:
    """(recall, precision) of proposals against GT objects at IoU ≥ threshold."""
    if len(props) == 0:
        return 0.0, 0.0
    iou = iou_matrix(gt_instance, props.labels(gt_instance.shape[0]))
    present = np.bincount(gt_instance[gt_instance >= 0]) > 0
    recall = float((iou.max(axis=1) >= threshold)[present].mean())
    precision = float((iou.max(axis=0) >= threshold).mean())
    return recall, precision
