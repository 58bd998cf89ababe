"""Structure planes (floor, walls, ceiling) found by RANSAC on the mesh surface, and the vertices on them."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

import search3d_rec.numba_threads  # noqa: F401  (a thread-safe layer; see the module)
from search3d_rec.scan import Mesh

RANSAC_ITERATIONS = 1000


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
    """Planes found by iterative RANSAC (`ransac_plane`), each judged as structure or not.

    Points are surface samples (uniform by area). A plane is structure when it (1) spans at least
    `min_extent` metres one way and half that the other (a scan often sees only the lower metre of a
    wall), (2) hides nothing: the surface found more than
    2·`distance` behind it, where the plane itself has surface, is under `hidden_fraction` of the plane's
    own samples — and (3) when `up` is given, is horizontal or vertical within `max_angle_deg`. Test (2)
    keeps table tops and shelves (the floor and legs lie under them) while accepting a wall with a window
    (what is seen through the hole is not behind the wall's surface). "Behind" is the side with fewer points.
    `up` only adds test (3): the planes themselves do not depend on it (see `judge_tilt`).
    """
    planes = _ransac_planes(points, distance, min_extent, hidden_fraction, max_planes, min_inlier_fraction, seed)
    return judge_tilt(planes, up, max_angle_deg)


def ransac_plane(points: np.ndarray, distance: float, iterations: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the points within `distance` of the best of `iterations` planes through three random points
    (most such points; ties: the first drawn) — the RANSAC of Open3D's `segment_plane`, made deterministic.
    Open3D runs its iterations on several threads that draw from one shared generator, so the same call on
    the same points found planes a few millimetres apart from run to run, and different objects downstream.
    Here the candidates come from `rng` up front and each one's count is exact and independent."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    tri = rng.integers(0, len(points), size=(iterations, 3))
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    normal = np.cross(b - a, c - a)
    norm = np.linalg.norm(normal, axis=1)
    valid = norm > 1e-12  # three distinct, non-collinear points
    normal[valid] /= norm[valid, None]
    offset = -np.einsum("ij,ij->i", normal, a)
    best = int(np.argmax(_inlier_counts(points, normal, offset, float(distance), valid)))
    n, d = normal[best], offset[best]
    dist = points[:, 0] * n[0] + points[:, 1] * n[1] + points[:, 2] * n[2] + d
    return np.flatnonzero(np.abs(dist) <= distance) if valid[best] else np.zeros(0, np.int64)


@numba.njit(parallel=True, cache=True)
def _inlier_counts(points, normals, offsets, distance, valid):  # pragma: no cover - compiled
    """Per candidate plane, how many points lie within `distance` (−1 for an invalid candidate)."""
    counts = np.full(normals.shape[0], -1, np.int64)
    for i in numba.prange(normals.shape[0]):
        if valid[i]:
            nx, ny, nz, d = normals[i, 0], normals[i, 1], normals[i, 2], offsets[i]
            c = 0
            for j in range(points.shape[0]):
                if abs(points[j, 0] * nx + points[j, 1] * ny + points[j, 2] * nz + d) <= distance:
                    c += 1
            counts[i] = c
    return counts


def judge_tilt(planes: list[Plane], up: np.ndarray | None, max_angle_deg: float = 15.0) -> list[Plane]:
    """Test (3) of `find_structure_planes`: structure planes neither horizontal nor vertical within
    `max_angle_deg` of `up` become "tilted" (no `up`: unchanged)."""
    if up is None:
        return list(planes)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    out = []
    for p in planes:
        cosang = abs(float(p.normal @ up))
        level = cosang >= np.cos(np.radians(max_angle_deg)) or cosang <= np.sin(np.radians(max_angle_deg))
        out.append(p if not p.structural or level else Plane(p.normal, p.offset, False, "tilted"))
    return out


def _ransac_planes(
    points: np.ndarray,
    distance: float,
    min_extent: float,
    hidden_fraction: float,
    max_planes: int,
    min_inlier_fraction: float,
    seed: int,
) -> list[Plane]:
    """Tests (1) and (2) of `find_structure_planes` over the planes RANSAC peels off one after another."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    rng = np.random.default_rng(seed)
    remaining = np.arange(points.shape[0])
    planes: list[Plane] = []
    for _ in range(max_planes):
        if remaining.size < max(3, min_inlier_fraction * points.shape[0]):
            break
        inl = remaining[ransac_plane(points[remaining], distance, RANSAC_ITERATIONS, rng)]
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
        planes.append(Plane(normal, offset, not reason, reason or "structure"))
        remaining = np.setdiff1d(remaining, inl, assume_unique=True)
    return planes


@dataclass
class PlaneSearch:
    """A mesh's surface samples and the planes found in them, judged without `up`: found once, used by the
    gravity estimate and again by the geometric object step (which adds its tilt test with `judge_tilt`)."""

    mesh: Mesh
    points: np.ndarray
    planes: list[Plane]
    settings: tuple[int, int, float, float, float]  # samples, seed, distance, min_extent, hidden_fraction

    def serves(self, mesh: Mesh, samples: int, seed: int, distance: float, min_extent: float,
               hidden_fraction: float) -> bool:
        """Whether this search is what those settings would find on `mesh` (the very same mesh object)."""
        return mesh is self.mesh and self.settings == (samples, seed, distance, min_extent, hidden_fraction)


def search_planes(mesh: Mesh, samples: int = 20000, seed: int = 0, distance: float = 0.03,
                  min_extent: float = 1.0, hidden_fraction: float = 0.2) -> PlaneSearch:
    """Sample `mesh`'s surface and find its planes (tests (1) and (2) of `find_structure_planes`)."""
    points = sample_surface(mesh, samples, seed)
    planes = find_structure_planes(points, distance, min_extent, hidden_fraction, up=None, seed=seed)
    return PlaneSearch(mesh, points, planes, (samples, seed, distance, min_extent, hidden_fraction))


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
    normals = mesh.vertex_normals()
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
