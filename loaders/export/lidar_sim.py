"""A simulated spinning LiDAR: ray-casts sweeps against a scan's mesh (instantaneous, no motion
distortion)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# --- ROS 2 message definitions (rosbag2 "ros2msg" concatenation) -------------------------------


# --- a simulated spinning LiDAR ----------------------------------------------------------------


@dataclass(frozen=True)
class LidarSpec:
    """A spinning multi-beam LiDAR: `beams` rings over `fov_deg` (elevation), `columns` azimuth steps."""

    beams: int = 16
    columns: int = 1024
    fov_deg: tuple[float, float] = (-15.0, 15.0)
    max_range: float = 30.0
    noise: float = 0.0  # range noise σ (m)
    every: int = 1  # one sweep every `every` frames


def lidar_directions(spec: LidarSpec) -> np.ndarray:
    """(beams, columns, 3) unit ray directions in the LiDAR frame (x forward, z up, counter-clockwise)."""
    elevation = np.deg2rad(np.linspace(spec.fov_deg[0], spec.fov_deg[1], spec.beams))[:, None]
    azimuth = 2 * np.pi * np.arange(spec.columns) / spec.columns
    return np.stack(
        np.broadcast_arrays(
            np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)
        ),
        axis=-1,
    )


class LidarSimulator:
    """Ray-casts one LiDAR sweep (instantaneous, no motion distortion) against a mesh."""

    def __init__(self, mesh, spec: LidarSpec) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)),
        )
        self.spec = spec
        self.directions = lidar_directions(spec)

    def sweep(self, lidar_to_world: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
        """x, y, z (LiDAR frame, NaN where nothing is hit in range) and intensity (|cos incidence|), (beams, columns)."""
        R, origin = lidar_to_world[:3, :3], lidar_to_world[:3, 3]
        d = self.directions.reshape(-1, 3)
        rays = np.hstack([np.broadcast_to(origin, d.shape), d @ R.T]).astype(np.float32)
        hits = self.scene.cast_rays(self._o3d.core.Tensor(rays))
        r = hits["t_hit"].numpy().astype(np.float64)
        if self.spec.noise > 0:
            r = r + np.random.default_rng([int(seed), 11]).normal(0.0, self.spec.noise, r.shape)
        r[~(np.isfinite(r) & (r <= self.spec.max_range))] = np.nan
        normals = hits["primitive_normals"].numpy()
        intensity = np.where(np.isfinite(r), np.abs(np.sum(normals * (d @ R.T), axis=1)), 0.0)
        xyz = d * r[:, None]
        shape = self.directions.shape[:2]
        return {
            "x": xyz[:, 0].reshape(shape),
            "y": xyz[:, 1].reshape(shape),
            "z": xyz[:, 2].reshape(shape),
            "intensity": intensity.reshape(shape),
        }
