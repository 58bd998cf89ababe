"""Ray-cast rendering of a synthetic room with Open3D's CPU `RaycastingScene` (headless).

Depth is z-depth along the optical axis (rays are K⁻¹[u, v, 1], so the hit parameter *is* z); colour is
the solid texture re-evaluated at the hit point, lit by a key light from above (Lambert), a camera fill
light and ambient, both scaled by ambient occlusion baked per vertex, plus a material-dependent highlight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from loaders.synthetic.catalog import MATERIALS
from loaders.synthetic.materials import SPECULAR, albedo

_KEY_LIGHT = (np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])).astype(np.float32)
_SPECULAR = np.array([SPECULAR[m] for m in MATERIALS], np.float32)


@dataclass
class TextureTable:
    """Per-surface texture parameters (a surface is one part or one structure element)."""

    material: np.ndarray  # (S,) int -> MATERIALS
    base_rgb: np.ndarray  # (S, 3) float
    origin: np.ndarray  # (S, 3) world point of the texture frame's origin
    axes: np.ndarray  # (S, 3, 3) columns: texture x, y, z axes in world
    offset: np.ndarray  # (S, 3) shift into the noise field (decorrelates surfaces)
    pattern: np.ndarray  # (S,) int PATTERN_*

    def texture_coords(self, surface: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Points (M, 3) in each one's surface texture frame: q = (p - origin) · axes + offset."""
        linear = self.axes.astype(np.float32)  # (S, 3, 3): q_j = sum_i p_i axes[s, i, j] + shift[s, j]
        shift = (self.offset - np.einsum("si,sij->sj", self.origin, self.axes)).astype(np.float32)
        p = np.asarray(points, np.float32)
        q = np.empty((len(p), 3), np.float32)
        for j in range(3):
            q[:, j] = shift[surface, j]
            for i in range(3):
                q[:, j] += p[:, i] * linear[surface, i, j]
        return q

    def albedo_at(self, surface: np.ndarray, points: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        q = self.texture_coords(surface, points)
        return albedo(self.material[surface], self.base_rgb[surface], q, self.pattern[surface], footprint)


def camera_directions(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H*W, 3) float32 K⁻¹[u, v, 1] for every pixel centre (z component 1, so ray parameter = z-depth)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return d_cam.reshape(-1, 3).astype(np.float32)


def pixel_rays(K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int,
               directions: np.ndarray | None = None) -> np.ndarray:
    """(H*W, 6) float32 rays: camera centre and unnormalised world direction R·K⁻¹[u, v, 1]."""
    d_cam = camera_directions(K, width, height) if directions is None else directions
    rays = np.empty((len(d_cam), 6), np.float32)
    rays[:, :3] = cam_to_world[:3, 3]
    rays[:, 3:] = d_cam @ cam_to_world[:3, :3].T.astype(np.float32)
    return rays


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3) float32 from consistently wound triangles."""
    v = np.asarray(vertices, np.float64)
    face_normal = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    out = np.zeros_like(v)
    for axis in range(3):
        for corner in range(3):
            out[:, axis] += np.bincount(faces[:, corner], weights=face_normal[:, axis], minlength=len(v))
    return (out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def smooth_on_mesh(values: np.ndarray, faces: np.ndarray, iterations: int) -> np.ndarray:
    """Average per-vertex values with their mesh neighbours (edges of `faces`), `iterations` times."""
    from scipy.sparse import coo_matrix

    n = len(values)
    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], np.arange(n)])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], np.arange(n)])
    adjacency = coo_matrix((np.ones(len(rows), np.float32), (rows, cols)), shape=(n, n)).tocsr()
    adjacency = adjacency + adjacency.T
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    out = np.asarray(values, np.float64)
    for _ in range(iterations):
        out = adjacency @ out / degree
    return out


class Renderer:
    """Holds the ray-casting acceleration structure for one mesh."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_surface: np.ndarray,
                 textures: TextureTable) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(faces, np.uint32)))
        self.faces = faces
        self.face_surface = face_surface
        self.textures = textures
        self._directions: dict[tuple, np.ndarray] = {}
        self.occlusion = np.ones(len(vertices), np.float32)  # set by bake_occlusion

    def cast(self, K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
        """Raw hits: 'depth' (H, W) z-depth with 0 = no hit, 'face' (H, W) int (-1 none), 'uv', 'normal', rays."""
        key = (width, height, *np.asarray(K, np.float64).ravel().tolist())
        if key not in self._directions:
            self._directions = {key: camera_directions(K, width, height)}
        rays = pixel_rays(K, cam_to_world, width, height, self._directions[key])
        hits = self.scene.cast_rays(self._o3d.core.Tensor(rays))
        t = hits["t_hit"].numpy()
        hit = np.isfinite(t)
        face = np.where(hit, hits["primitive_ids"].numpy().astype(np.int64), -1)
        return {
            "rays": rays,
            "t": np.where(hit, t, 0.0).astype(np.float32),
            "hit": hit,
            "face": face,
            "uv": hits["primitive_uvs"].numpy(),
            "normal": hits["primitive_normals"].numpy(),
            "shape": np.array([height, width]),
        }

    def shade(self, cast: dict[str, np.ndarray], fx: float) -> np.ndarray:
        """(H, W, 3) uint8 colour of the hits in `cast`."""
        height, width = cast["shape"]
        out = np.zeros((height * width, 3), dtype=np.uint8)
        hit = cast["hit"]
        if not hit.any():
            return out.reshape(height, width, 3)
        rays, t = cast["rays"][hit], cast["t"][hit]
        direction = rays[:, 3:]
        inv_length = 1.0 / np.sqrt(np.einsum("ij,ij->i", direction, direction))
        view = -direction * inv_length[:, None]
        points = rays[:, :3] + direction * t[:, None]
        normal = cast["normal"][hit]
        facing = np.einsum("ij,ij->i", normal, view)
        normal *= np.where(facing < 0, -1.0, 1.0).astype(np.float32)[:, None]  # light the side the camera sees
        cos_view = np.abs(facing)
        footprint = t / inv_length / fx / np.maximum(cos_view, 0.25)
        surface = self.face_surface[cast["face"][hit]]
        base = self.textures.albedo_at(surface, points, footprint)
        key = np.clip(normal @ _KEY_LIGHT, 0.0, 1.0)
        ao = self._interpolate(self.occlusion, cast["face"][hit], cast["uv"][hit])
        light = ao * (0.36 + 0.24 * cos_view) + key * (0.2 + 0.3 * ao)
        rgb = base * light[:, None]
        gloss = _SPECULAR[self.textures.material[surface]]
        shiny = np.flatnonzero(gloss > 0)
        half = view[shiny] + _KEY_LIGHT
        cos_half = np.einsum("ij,ij->i", normal[shiny], half) / np.sqrt(np.einsum("ij,ij->i", half, half))
        rgb[shiny] += (gloss[shiny] * np.clip(cos_half, 0, 1) ** 40)[:, None]
        out[hit] = np.clip(rgb * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)
        return out.reshape(height, width, 3)

    def _interpolate(self, values: np.ndarray, face: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Barycentric interpolation of per-vertex `values` at hits (face ids, (u, v) weights of corners 1, 2)."""
        corners = self.faces[face]
        u, v = uv[:, 0], uv[:, 1]
        return values[corners[:, 0]] * (1 - u - v) + values[corners[:, 1]] * u + values[corners[:, 2]] * v

    def bake_occlusion(self, vertices: np.ndarray, rng: np.random.Generator, rays_per_vertex: int = 5,
                       radius: float = 0.5, smoothing: int = 4) -> np.ndarray:
        """Ambient occlusion per vertex in [0, 1] (1 = open): darkens contact areas, corners and undersides.

        Cosine-weighted rays (normal + random unit vector) from each vertex; a hit at distance t < radius
        occludes by 1 - t/radius; the estimate is then averaged over mesh neighbours `smoothing` times.
        Computed once per scene, interpolated at render time."""
        normals = vertex_normals(vertices, self.faces)
        n, k = len(vertices), rays_per_vertex
        u = rng.normal(size=(n, k, 3)).astype(np.float32)
        u /= np.linalg.norm(u, axis=2, keepdims=True)
        directions = normals[:, None, :] + u
        directions /= np.maximum(np.linalg.norm(directions, axis=2, keepdims=True), 1e-6)
        origins = np.broadcast_to((vertices + 2e-3 * normals)[:, None, :], (n, k, 3))
        rays = np.concatenate([origins, directions], axis=2).reshape(-1, 6).astype(np.float32)
        t = self.scene.cast_rays(self._o3d.core.Tensor(rays))["t_hit"].numpy().reshape(n, k)
        occlusion = np.clip(1.0 - t / radius, 0.0, 1.0)  # inf -> 0
        self.occlusion = smooth_on_mesh(1.0 - occlusion.mean(axis=1), self.faces, smoothing).astype(np.float32)
        return self.occlusion

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance from each point (M, 3) to the mesh surface."""
        query = self._o3d.core.Tensor(np.asarray(points, np.float32))
        return self.scene.compute_distance(query).numpy()
