"""The depth the 2D segmenter sees (paper step 5, §5.1): the scene mesh rendered at the frame's pose, not the
sensor's depth.

Why: the default segmenter cuts regions at depth steps and creases, and real depth (quantised disparity,
axial noise, holes at edges and in projector shadows) breaks both cues. Measured on Kinect-model frames
(README, "Parts on realistic depth"), the holes bridge depth steps (a pixel without depth has no depth term, so regions bleed
through the speckle at every discontinuity) and the noise turns per-pixel normals random (median error
52° at 1-px differences), so regions fragment. The mesh — given, or TSDF-fused from the same frames, which
averages the noise away — has neither problem and is already in the frame's coordinates.

`SegmentDepth` renders that mesh with Open3D's ray casting every `stride` pixels (nearest-upsampled: half
resolution keeps region purity within 0.01 of full resolution at a quarter of the rays); pixels the mesh
does not cover take the sensor's depth with its small holes filled (`fill_holes`). With `source="sensor"`
only the hole-filled sensor depth is used.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.scan import Frame, Mesh

DEPTH_SOURCES = ("mesh", "sensor")
DepthSource = Literal["mesh", "sensor"]


def fill_holes(depth: np.ndarray, max_px: int = 16) -> np.ndarray:
    """Depth with holes up to about `max_px` wide filled from the outside in: each pass (a 5×5 maximum
    filter) gives the hole pixels within 2 px of valid depth the farthest of those depths.

    Holes of structured-light and stereo sensors sit at discontinuities and in projector shadows. A pixel
    without depth has no depth term in the segmenter, so regions bleed across a depth step through the
    speckle; filled, every pixel is on one side of the step. Larger holes (out of range, windows) stay 0."""
    out = np.asarray(depth, dtype=np.float32).copy()
    kernel = np.ones((5, 5), np.uint8)  # grows the fill by 2 px per pass
    for _ in range(max(0, int(max_px)) // 2):
        hole = out <= 0
        if not hole.any():
            break
        out = np.where(hole, cv2.dilate(out, kernel), out)
    return out


def pixel_rays(K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int, stride: int) -> np.ndarray:
    """(h, w, 6) float32 world rays (origin, direction with camera z = 1) through every `stride`-th pixel.

    Pixel centres sit at integer coordinates, as in `project` (Open3D's `create_rays_pinhole` shoots through
    u + 0.5, half a pixel off this convention)."""
    u = np.arange(0, width, stride, dtype=np.float64)
    v = np.arange(0, height, stride, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
    directions = cam @ np.asarray(cam_to_world, dtype=np.float64)[:3, :3].T
    origins = np.broadcast_to(np.asarray(cam_to_world, dtype=np.float64)[:3, 3], directions.shape)
    return np.concatenate([origins, directions], axis=-1).astype(np.float32)


@dataclass
class SegmentDepth:
    """Per-frame depth for the 2D segmenter: the mesh rendered at the frame's pose (`source="mesh"`), else
    or where the mesh is missing, the sensor's depth with its holes filled."""

    mesh: Mesh | None
    source: DepthSource = "mesh"
    stride: int = 2  # px between rendered rays
    fill_px: int = 16  # widest sensor-depth hole that is filled
    _scene: object = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.source not in DEPTH_SOURCES:
            raise InputError(f"unknown 2D-segment depth source {self.source!r}; choose one of {DEPTH_SOURCES}")
        if self.stride < 1 or self.fill_px < 0:
            raise InputError(f"need stride >= 1 and fill_px >= 0 (got {self.stride}, {self.fill_px})")

    @property
    def renders(self) -> bool:
        return self.source == "mesh" and self.mesh is not None and self.mesh.faces.size > 0

    def _raycasting(self):
        if self._scene is None:
            import open3d as o3d

            mesh = o3d.t.geometry.TriangleMesh()
            mesh.vertex.positions = o3d.core.Tensor(self.mesh.vertices)
            mesh.triangle.indices = o3d.core.Tensor(self.mesh.faces)
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(mesh)
        return self._scene

    def render(self, K: np.ndarray, cam_to_world: np.ndarray, width: int, height: int) -> np.ndarray:
        """(height, width) float32 z-depth of the mesh (0 = no surface), rays every `stride` px."""
        import open3d as o3d

        rays = pixel_rays(K, cam_to_world, width, height, self.stride)
        # every core: the call holds the GIL, so the caller waits for it in any case
        t = self._raycasting().cast_rays(o3d.core.Tensor(rays), nthreads=0)["t_hit"].numpy()
        t = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
        if self.stride > 1:
            t = np.repeat(np.repeat(t, self.stride, axis=0), self.stride, axis=1)[:height, :width]
        return np.ascontiguousarray(t)

    def __call__(self, frame: Frame) -> np.ndarray:
        """The depth the segmenter sees for `frame` (the fusion's visibility test keeps the sensor's: on
        Kinect-model frames, visibility from the rendered depth changed part AP50 by -1.2 points, noise)."""
        if not self.renders or frame.cam_to_world is None:
            return self.filled(frame.depth)
        rendered = self.render(frame.K, frame.cam_to_world, frame.width, frame.height)
        missed = rendered <= 0
        if not missed.any():
            return rendered
        return np.where(missed, self.filled(frame.depth), rendered).astype(np.float32)

    def filled(self, depth: np.ndarray) -> np.ndarray:
        """The sensor's depth with its small holes filled (unchanged when `fill_px` is 0)."""
        return fill_holes(depth, self.fill_px) if self.fill_px else depth
