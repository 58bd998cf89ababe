"""Ray-cast rendering of a synthetic room with Open3D's CPU `RaycastingScene` (headless).

Depth is z-depth along the optical axis (rays are K⁻¹[u, v, 1], so the hit parameter *is* z); colour is
the solid texture re-evaluated at the hit point, lit by a key light from above (Lambert), a camera fill
light and ambient, both scaled by ambient occlusion baked per vertex, plus a material-dependent highlight.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

import search3d_rec.numba_threads  # noqa: F401  (a thread-safe layer; see the module)
from loaders.synthetic.catalog import MATERIALS
from loaders.synthetic.materials import LATTICE, SPECULAR, albedo, albedo_sample

_KEY_LIGHT = (np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])).astype(np.float32)


@dataclass
class Lighting:
    """Scene lighting: key light direction (towards the light), colour tint and exposure."""

    direction: np.ndarray = field(default_factory=lambda: _KEY_LIGHT.copy())
    tint: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))
    exposure: float = 1.0

    @staticmethod
    def random(rng: np.random.Generator) -> Lighting:
        """Key light 50–80° above the horizon from any side, warm to cool tint, ±15 % exposure."""
        azimuth, elevation = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(50, 80))
        direction = np.array(
            [np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)],
            np.float32,
        )
        warmth = rng.uniform(-0.06, 0.08)
        tint = np.array([1 + warmth, 1.0, 1 - warmth], np.float32)
        return Lighting(direction, tint, float(rng.uniform(0.9, 1.15)))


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


def pixel_rays(
    K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int, directions: np.ndarray | None = None
) -> np.ndarray:
    """(H*W, 6) float32 rays: camera centre and unnormalised world direction R·K⁻¹[u, v, 1]."""
    d_cam = camera_directions(K, width, height) if directions is None else directions
    rays = np.empty((len(d_cam), 6), np.float32)
    rays[:, :3] = cam_to_world[:3, 3]
    rays[:, 3:] = np.einsum(
        "ij,kj->ik", d_cam, cam_to_world[:3, :3].astype(np.float32)
    )  # einsum: no BLAS threads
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


@numba.njit(cache=True, fastmath=True, parallel=True)
def _shade_pixels(
    lat,
    origin,
    directions,
    t,
    face,
    uv,
    normal,
    faces,
    face_surface,
    occlusion,
    material,
    base_rgb,
    linear,
    shift,
    pattern,
    gloss,
    fx,
    light,
    tint,
    out,
):
    """Texture and light every hit pixel (fused loop: no per-pixel temporaries)."""
    for p in numba.prange(len(t)):
        f = face[p]
        if f < 0:
            continue
        dx, dy, dz = directions[p, 0], directions[p, 1], directions[p, 2]
        inv_len = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
        vx, vy, vz = -dx * inv_len, -dy * inv_len, -dz * inv_len
        px, py, pz = origin[0] + dx * t[p], origin[1] + dy * t[p], origin[2] + dz * t[p]
        nx, ny, nz = normal[p, 0], normal[p, 1], normal[p, 2]
        facing = nx * vx + ny * vy + nz * vz
        if facing < 0:  # light the side the camera sees
            nx, ny, nz, facing = -nx, -ny, -nz, -facing
        footprint = t[p] / inv_len / fx / max(facing, 0.25)
        s = face_surface[f]
        qx = shift[s, 0] + px * linear[s, 0, 0] + py * linear[s, 1, 0] + pz * linear[s, 2, 0]
        qy = shift[s, 1] + px * linear[s, 0, 1] + py * linear[s, 1, 1] + pz * linear[s, 2, 1]
        qz = shift[s, 2] + px * linear[s, 0, 2] + py * linear[s, 1, 2] + pz * linear[s, 2, 2]
        r, g, b = albedo_sample(
            lat,
            material[s],
            pattern[s],
            base_rgb[s, 0],
            base_rgb[s, 1],
            base_rgb[s, 2],
            qx,
            qy,
            qz,
            footprint,
        )
        u, v = uv[p, 0], uv[p, 1]
        ao = occlusion[faces[f, 0]] * (1 - u - v) + occlusion[faces[f, 1]] * u + occlusion[faces[f, 2]] * v
        key = max(nx * light[0] + ny * light[1] + nz * light[2], 0.0)
        shade = ao * (0.36 + 0.24 * facing) + key * (0.2 + 0.3 * ao)
        highlight = 0.0
        if gloss[s] > 0:
            hx, hy, hz = vx + light[0], vy + light[1], vz + light[2]
            cos_half = (nx * hx + ny * hy + nz * hz) / np.sqrt(hx * hx + hy * hy + hz * hz)
            highlight = gloss[s] * max(cos_half, 0.0) ** 40
        out[p, 0] = np.uint8(min(max((r * shade + highlight) * tint[0] * 255.0 + 0.5, 0.0), 255.0))
        out[p, 1] = np.uint8(min(max((g * shade + highlight) * tint[1] * 255.0 + 0.5, 0.0), 255.0))
        out[p, 2] = np.uint8(min(max((b * shade + highlight) * tint[2] * 255.0 + 0.5, 0.0), 255.0))


class Renderer:
    """Holds the ray-casting acceleration structure for one mesh."""

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        face_surface: np.ndarray,
        textures: TextureTable,
        lighting: Lighting | None = None,
    ) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(faces, np.uint32))
        )
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.face_surface = np.ascontiguousarray(face_surface, np.int64)
        self.textures = textures
        self.lighting = lighting or Lighting()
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
        out = np.zeros((height * width, 3), np.uint8)
        self._launch_shade(cast, fx, out)
        return out.reshape(height, width, 3)

    def _launch_shade(self, cast: dict[str, np.ndarray], fx: float, out: np.ndarray) -> None:
        """Run the fused texture-and-light kernel over all pixels of `cast` into `out` (H*W, 3)."""
        tex = self.textures
        linear = tex.axes.astype(np.float32)
        shift = (tex.offset - np.einsum("si,sij->sj", tex.origin, tex.axes)).astype(np.float32)
        rays = cast["rays"]
        _shade_pixels(
            LATTICE,
            rays[0, :3].copy(),
            np.ascontiguousarray(rays[:, 3:]),
            cast["t"],
            cast["face"],
            cast["uv"],
            cast["normal"],
            self.faces,
            self.face_surface,
            self.occlusion,
            tex.material.astype(np.int64),
            tex.base_rgb.astype(np.float32),
            linear,
            shift,
            tex.pattern.astype(np.int64),
            _SPECULAR[tex.material],
            np.float32(fx),
            self.lighting.direction.astype(np.float32),
            (self.lighting.tint * self.lighting.exposure).astype(np.float32),
            out,
        )

    def bake_occlusion(
        self,
        vertices: np.ndarray,
        rng: np.random.Generator,
        rays_per_vertex: int = 5,
        radius: float = 0.5,
        smoothing: int = 4,
    ) -> np.ndarray:
        """Ambient occlusion per vertex in [0, 1] (1 = open): darkens contact areas, corners and undersides.

        Cosine-weighted rays (normal + random unit vector) from each vertex; a ray blocked within radius/2
        occludes fully, one blocked only within radius half; the estimate is then averaged over mesh neighbours `smoothing` times.
        Computed once per scene, interpolated at render time."""
        normals = vertex_normals(vertices, self.faces)
        n, k = len(vertices), rays_per_vertex
        u = rng.normal(size=(n, k, 3)).astype(np.float32)
        u /= np.linalg.norm(u, axis=2, keepdims=True)
        directions = normals[:, None, :] + u
        directions /= np.maximum(np.linalg.norm(directions, axis=2, keepdims=True), 1e-6)
        origins = np.broadcast_to((vertices + 2e-3 * normals)[:, None, :], (n, k, 3))
        rays = self._o3d.core.Tensor(
            np.concatenate([origins, directions], axis=2).reshape(-1, 6).astype(np.float32)
        )
        # any-hit tests within two ranges approximate a falloff with distance and are much cheaper than
        # closest-hit queries
        occlusion = np.zeros(n, np.float32)
        for reach in (radius / 2, radius):
            blocked = self.scene.test_occlusions(rays, tnear=0.0, tfar=reach).numpy().reshape(n, k)
            occlusion += blocked.mean(axis=1) / 2
        self.occlusion = smooth_on_mesh(1.0 - occlusion, self.faces, smoothing).astype(np.float32)
        return self.occlusion

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance from each point (M, 3) to the mesh surface."""
        query = self._o3d.core.Tensor(np.asarray(points, np.float32))
        return self.scene.compute_distance(query).numpy()
