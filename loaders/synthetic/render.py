"""Ray-cast rendering of a synthetic room with Open3D's CPU `RaycastingScene` (headless).

Depth is z-depth along the optical axis (rays are K⁻¹[u, v, 1], so the hit parameter *is* z); colour is
the solid texture re-evaluated at the hit point, lit by a key light from above, a camera fill light and
ambient, with a material-dependent highlight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from loaders.synthetic.catalog import MATERIALS
from loaders.synthetic.materials import SPECULAR, albedo

_KEY_LIGHT = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])
_SPECULAR = np.array([SPECULAR[m] for m in MATERIALS])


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
        """Points (M, 3) in each one's surface texture frame."""
        local = np.einsum("mi,mij->mj", points - self.origin[surface], self.axes[surface])
        return local + self.offset[surface]

    def albedo_at(self, surface: np.ndarray, points: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        q = self.texture_coords(surface, points)
        return albedo(self.material[surface], self.base_rgb[surface], q, self.pattern[surface], footprint)


def pixel_rays(K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H*W, 6) float32 rays: camera centre and unnormalised world direction R·K⁻¹[u, v, 1]."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    d_world = d_cam @ cam_to_world[:3, :3].T
    origin = np.broadcast_to(cam_to_world[:3, 3], d_world.shape)
    return np.ascontiguousarray(np.concatenate([origin, d_world], axis=1), dtype=np.float32)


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

    def cast(self, K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
        """Raw hits: 'depth' (H, W) z-depth with 0 = no hit, 'face' (H, W) int (-1 none), 'uv', 'normal', rays."""
        rays = pixel_rays(K, cam_to_world, width, height)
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
        out = np.zeros((height * width, 3), dtype=np.float64)
        hit = cast["hit"]
        if not hit.any():
            return out.reshape(height, width, 3).astype(np.uint8)
        rays, t = cast["rays"][hit].astype(np.float64), cast["t"][hit].astype(np.float64)
        direction = rays[:, 3:]
        length = np.linalg.norm(direction, axis=1)
        view = -direction / length[:, None]
        points = rays[:, :3] + direction * t[:, None]
        normal = cast["normal"][hit].astype(np.float64)
        facing = np.einsum("ij,ij->i", normal, view)
        normal *= np.where(facing < 0, -1.0, 1.0)[:, None]  # light the side the camera sees
        cos_view = np.clip(np.einsum("ij,ij->i", normal, view), 0.0, 1.0)
        footprint = t * length / fx / np.maximum(cos_view, 0.25)
        surface = self.face_surface[cast["face"][hit]]
        base = self.textures.albedo_at(surface, points, footprint)
        key = np.clip(normal @ _KEY_LIGHT, 0.0, 1.0)
        light = 0.38 + 0.5 * key + 0.22 * cos_view
        half = view + _KEY_LIGHT
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        highlight = _SPECULAR[self.textures.material[surface]] * np.clip(np.einsum("ij,ij->i", normal, half), 0, 1) ** 40
        rgb = base * light[:, None] + highlight[:, None]
        out[hit] = np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5
        return out.reshape(height, width, 3).astype(np.uint8)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance from each point (M, 3) to the mesh surface."""
        query = self._o3d.core.Tensor(np.asarray(points, np.float32))
        return self.scene.compute_distance(query).numpy()
