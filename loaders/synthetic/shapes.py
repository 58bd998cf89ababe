"""Dense, welded triangle-mesh primitives (boxes, rounded boxes, surfaces of revolution) built with numpy.

Every primitive is one connected mesh with roughly `spacing` metres between neighbouring vertices, so a
geometric segmenter sees realistic density, and with outward-facing triangle winding.
"""

from __future__ import annotations

import numpy as np

Geometry = tuple[np.ndarray, np.ndarray]  # vertices (N, 3) float64, faces (F, 3) int64


def _steps(length: float, spacing: float, minimum: int = 1) -> int:
    return max(minimum, int(np.ceil(length / spacing - 1e-9)))


def _grid_faces(rows: int, cols: int, offset: int = 0) -> np.ndarray:
    """Two triangles per cell of a (rows+1) x (cols+1) vertex grid laid out row-major."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    v00 = r * (cols + 1) + c
    v01, v10, v11 = v00 + 1, v00 + cols + 1, v00 + cols + 2
    tris = np.concatenate([np.stack([v00, v10, v11], -1), np.stack([v00, v11, v01], -1)], axis=0)
    return tris.reshape(-1, 3) + offset


def weld(vertices: np.ndarray, faces: np.ndarray, tol: float = 1e-6) -> Geometry:
    """Merge coincident vertices and drop degenerate triangles, making touching patches one mesh."""
    keys = np.round(vertices / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return vertices[first], faces[keep]


def orient_outward(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Flip triangles whose normal points towards `centre` (correct for star-shaped primitives)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    inward = np.einsum("ij,ij->i", normal, (a + b + c) / 3.0 - centre) < 0
    faces = faces.copy()
    faces[inward] = faces[inward][:, [0, 2, 1]]
    return faces


def box(size: tuple[float, float, float], spacing: float, centre=(0.0, 0.0, 0.0)) -> Geometry:
    """Closed axis-aligned box of the given full size, centred at `centre`."""
    size = np.asarray(size, dtype=np.float64)
    counts = [_steps(s, spacing) for s in size]
    verts, faces = [], []
    n = 0
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        lin_u = np.linspace(-size[u] / 2, size[u] / 2, counts[u] + 1)
        lin_v = np.linspace(-size[v] / 2, size[v] / 2, counts[v] + 1)
        gu, gv = np.meshgrid(lin_u, lin_v, indexing="ij")
        for sign in (-1.0, 1.0):
            p = np.zeros((gu.size, 3))
            p[:, u], p[:, v], p[:, axis] = gu.ravel(), gv.ravel(), sign * size[axis] / 2
            verts.append(p)
            faces.append(_grid_faces(counts[u], counts[v], n))
            n += len(p)
    V, F = weld(np.concatenate(verts), np.concatenate(faces))
    F = orient_outward(V, F, np.zeros(3))
    return V + np.asarray(centre, dtype=np.float64), F


def rounded_box(
    size: tuple[float, float, float],
    radius: float,
    spacing: float,
    centre=(0.0, 0.0, 0.0),
    bulge: float = 0.0,
) -> Geometry:
    """Box with edges and corners rounded by `radius` (cushions, mattresses); `bulge` puffs the top/bottom."""
    size = np.asarray(size, dtype=np.float64)
    radius = float(min(radius, size.min() / 2 * 0.999))
    V, F = box(tuple(size), spacing)
    inner = size / 2 - radius
    core = np.clip(V, -inner, inner)
    offset = V - core
    norm = np.linalg.norm(offset, axis=1, keepdims=True)
    V = core + radius * offset / np.maximum(norm, 1e-12)
    if bulge:
        rx = V[:, 0] / (size[0] / 2)
        ry = V[:, 1] / (size[1] / 2)
        V[:, 2] *= 1.0 + bulge * np.clip(1.0 - rx**2, 0, 1) * np.clip(1.0 - ry**2, 0, 1)
    F = orient_outward(V, F, np.zeros(3))
    return V + np.asarray(centre, dtype=np.float64), F


def _resample_profile(profile: np.ndarray, spacing: float) -> np.ndarray:
    """Insert points along a (r, z) polyline so that consecutive points are at most `spacing` apart."""
    out = [profile[:1]]
    for a, b in zip(profile[:-1], profile[1:], strict=True):
        n = _steps(float(np.linalg.norm(b - a)), spacing)
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)


def lathe(profile: list[tuple[float, float]], spacing: float, centre=(0.0, 0.0, 0.0)) -> Geometry:
    """Surface of revolution about the z axis of a (radius, z) polyline; radius 0 makes a pole vertex."""
    prof = _resample_profile(np.asarray(profile, dtype=np.float64), spacing)
    n_theta = _steps(2 * np.pi * prof[:, 0].max(), spacing, minimum=12)
    theta = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    rings = [(r * np.cos(theta), r * np.sin(theta), np.full(n_theta, z)) for r, z in prof]
    V = np.concatenate([np.stack(ring, -1) for ring in rings])
    idx = np.arange(len(prof))[:, None] * n_theta + np.arange(n_theta)[None, :]
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    F = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    V, F = weld(V, F, tol=1e-7)
    z_mid = 0.5 * (prof[:, 1].min() + prof[:, 1].max())
    F = orient_outward(V, F, np.array([0.0, 0.0, z_mid]))
    return V + np.asarray(centre, dtype=np.float64), F


def cylinder(radius: float, height: float, spacing: float, centre=(0.0, 0.0, 0.0)) -> Geometry:
    """Closed cylinder along z from centre.z to centre.z + height."""
    return lathe([(0, 0), (radius, 0), (radius, height), (0, height)], spacing, centre)


def frustum(
    r_bottom: float, r_top: float, height: float, spacing: float, centre=(0.0, 0.0, 0.0), closed: bool = True
) -> Geometry:
    """Truncated cone along z; `closed=False` leaves both ends open (a lamp shade)."""
    profile = [(r_bottom, 0), (r_top, height)]
    if closed:
        profile = [(0, 0), *profile, (0, height)]
    return lathe(profile, spacing, centre)


def transform(vertices: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Apply x -> R x + t to (N, 3) points."""
    return np.einsum("ij,kj->ik", vertices, np.asarray(rotation, dtype=np.float64)) + np.asarray(translation)


def rotation_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def plane(origin, u_edge, v_edge, spacing: float) -> Geometry:
    """Flat rectangle origin + a*u_edge + b*v_edge (a, b in [0, 1]); its normal is u_edge x v_edge."""
    origin, u_edge, v_edge = (np.asarray(x, dtype=np.float64) for x in (origin, u_edge, v_edge))
    nu, nv = _steps(float(np.linalg.norm(u_edge)), spacing), _steps(float(np.linalg.norm(v_edge)), spacing)
    a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    V = origin + a.reshape(-1, 1) * u_edge + b.reshape(-1, 1) * v_edge
    F = _grid_faces(nu, nv)
    a0, b0, c0 = V[F[0]]
    if np.dot(np.cross(b0 - a0, c0 - a0), np.cross(u_edge, v_edge)) < 0:
        F = F[:, [0, 2, 1]]
    return V, F
