"""A structured-light RGB-D sensor model for the synthetic renderer (``sensor=kinect``).

The clean renderer returns exact z-depth and noise-free colour; real depth cameras do not. `KinectSensor`
degrades a rendered frame the way a first-generation Kinect / PrimeSense camera does, deterministically
per (room seed, frame):

Depth
  * **Axial noise** σ_z(z, θ) = 0.0012 + 0.0019·(z − 0.4)² + 0.0001/√z · θ²/(π/2 − θ)² metres at depth z
    and incidence angle θ (Nguyen, Izadi & Lovell, "Modeling Kinect Sensor Noise for Improved 3D
    Reconstruction and Tracking", 3DIMPVT 2012, eq. 5). That σ was *measured* on quantised output, so the
    Gaussian part is reduced by the quantisation's own variance (Δz²/12, Sheppard) and the total matches it.
  * **Disparity quantisation**: depth comes from disparity d = f·b / z with f = 580 px, baseline
    b = 7.5 cm, in 1/8-pixel steps (Khoshelham & Elberink, "Accuracy and Resolution of Kinect Depth Data",
    Sensors 2012), i.e. depth steps of z² / (8·f·b): 3 mm at 1 m, 2.6 cm at 3 m.
  * **Lateral noise at edges**: within 2 px of a depth discontinuity a pixel reads the depth of a
    neighbour displaced by N(0, σ_L) px in x and y, σ_L(θ) = 0.8 + 0.035·θ/(π/2 − θ) px (Nguyen et al. eq.
    4), as the random pixel shifts of the ICL-NUIM noise model (Handa et al., ICRA 2014): ragged edges that
    mix foreground and background.
  * **Missing depth**: (1) projector shadows — the emitter sits a baseline beside the camera, and a
    surface it cannot see gets no pattern; a pixel is dropped when, along its image row, a closer surface
    covers it in the projector's view (projector column u + d(u) below the running maximum); (2) at depth
    discontinuities (relative jump > 5 % within 1 px) half the pixels fail the correlation window;
    (3) grazing angles — the drop probability rises linearly from 0 at θ = 72° to 1 at 88° (Nguyen et al.
    report σ exploding past ~70°); (4) outside the range [0.5, 5] m (Khoshelham & Elberink 2012).
  * **Colour/depth motion** (``depth_lag``, off by default): depth is rendered at the pose `depth_lag`
    frames later than colour (lerp + slerp towards the next pose), the unsynchronised streams of a
    hand-held Kinect v1.

Colour
  * per-frame auto-exposure gain (log-normal, σ = 0.08) and white-balance gains per channel (σ = 0.03),
  * a Gaussian blur of σ = 0.7 px (optics, Bayer demosaicing) and read noise of 1.5 grey levels.

The model is selected in the URI (``synthetic:living_room?seed=3&sensor=kinect``); without it frames are
the clean renderer's (what the demo encoder was trained on).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SENSORS = ("kinect",)


def axial_sigma(z: np.ndarray, theta: np.ndarray | float = 0.0) -> np.ndarray:
    """Nguyen et al. (2012) axial noise σ_z in metres at depth z (m) and incidence angle θ (rad)."""
    z = np.asarray(z, np.float64)
    theta = np.minimum(np.asarray(theta, np.float64), np.radians(89.0))
    angle = 0.0001 / np.sqrt(np.maximum(z, 1e-3)) * theta**2 / (np.pi / 2 - theta) ** 2
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + angle


def lateral_sigma_px(theta: np.ndarray | float) -> np.ndarray:
    """Nguyen et al. (2012) lateral noise σ_L in pixels at incidence angle θ (rad)."""
    theta = np.minimum(np.asarray(theta, np.float64), np.radians(89.0))
    return 0.8 + 0.035 * theta / (np.pi / 2 - theta)


@dataclass(frozen=True)
class KinectSensor:
    """Parameters of the structured-light sensor model (see module docstring for sources)."""

    focal_px: float = 580.0  # IR camera focal length at 640 px width
    baseline: float = 0.075  # metres between emitter and IR camera
    subpixel: int = 8  # disparity steps per pixel
    min_range: float = 0.5
    max_range: float = 5.0
    grazing_start_deg: float = 72.0
    grazing_end_deg: float = 88.0
    edge_jump: float = 0.05  # relative depth jump that counts as a discontinuity
    edge_drop: float = 0.5  # probability a pixel at a discontinuity has no depth
    depth_lag: float = 0.0  # frames by which depth lags colour
    exposure_sigma: float = 0.08
    white_balance_sigma: float = 0.03
    blur_sigma: float = 0.7
    read_noise: float = 1.5  # grey levels

    def quantisation_step(self, z: np.ndarray) -> np.ndarray:
        """Depth step (m) of one disparity step at depth z: z² / (subpixel·f·b)."""
        return np.asarray(z, np.float64) ** 2 / (self.subpixel * self.focal_px * self.baseline)

    def quantise(self, z: np.ndarray) -> np.ndarray:
        """Depth rounded to the nearest representable disparity (z > 0)."""
        fb = self.focal_px * self.baseline
        disparity = np.round(fb / z * self.subpixel) / self.subpixel
        return fb / np.maximum(disparity, 1.0 / self.subpixel)

    def degrade_depth(
        self, depth: np.ndarray, incidence: np.ndarray, width_scale: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Noisy float32 depth (0 = missing) from exact z-depth (0 = no hit) and incidence angles (rad).

        `width_scale` is the rendered width / 640: shadows and pixel shifts are measured in sensor
        pixels, scaled to the rendered image."""
        h, w = depth.shape
        valid = depth > 0
        z = np.where(valid, depth, 0.0).astype(np.float64)
        fb_px = self.focal_px * self.baseline * width_scale  # disparity in rendered pixels = fb_px / z
        disparity = np.where(valid, fb_px / np.maximum(z, 1e-6), 0.0)

        # projector shadow: hidden in the emitter's view along the row
        projector = np.arange(w)[None, :] + disparity
        shadow = valid & (projector < np.maximum.accumulate(projector, axis=1) - 0.5)

        # discontinuities: the largest relative jump to a 4-neighbour
        jump = np.zeros((h, w))
        padded = np.pad(z, 1, mode="edge")
        for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):  # 4-neighbours; the image border repeats itself
            other = padded[dy : dy + h, dx : dx + w]
            both = valid & (other > 0)
            rel = np.abs(z - other) / np.maximum(np.minimum(z, other), 1e-6)
            jump = np.maximum(jump, np.where(both, rel, np.where(valid, 1.0, 0.0)))
        edge = valid & (jump > self.edge_jump)
        near_edge = _dilate(edge, 2)

        # lateral noise: near edges, read a displaced neighbour's depth
        theta = np.where(valid, incidence, 0.0)
        sigma_l = lateral_sigma_px(theta) * width_scale
        dy, dx = rng.normal(size=(2, h, w)) * sigma_l
        rows = np.clip(np.rint(np.arange(h)[:, None] + dy), 0, h - 1).astype(np.int64)
        cols = np.clip(np.rint(np.arange(w)[None, :] + dx), 0, w - 1).astype(np.int64)
        z = np.where(near_edge, z[rows, cols], z)
        theta = np.where(near_edge, theta[rows, cols], theta)
        valid = z > 0

        # axial noise (Gaussian part reduced by the quantisation's variance), then quantisation
        sigma = axial_sigma(np.maximum(z, 1e-3), theta)
        step = self.quantisation_step(z)
        gaussian = np.sqrt(np.maximum(sigma**2 - step**2 / 12.0, 0.25 * sigma**2))
        noisy = self.quantise(np.maximum(z + rng.normal(size=(h, w)) * gaussian, 1e-3))

        keep = valid & ~shadow
        keep &= ~(edge & (rng.random((h, w)) < self.edge_drop))
        start, end = np.radians(self.grazing_start_deg), np.radians(self.grazing_end_deg)
        keep &= rng.random((h, w)) >= np.clip((theta - start) / (end - start), 0.0, 1.0)
        keep &= (noisy >= self.min_range) & (noisy <= self.max_range)
        return np.where(keep, noisy, 0.0).astype(np.float32)

    def degrade_color(self, color: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Colour with exposure and white-balance gains, a slight blur and read noise (uint8)."""
        import cv2

        gain = np.exp(rng.normal(0.0, self.exposure_sigma) + rng.normal(0.0, self.white_balance_sigma, 3))
        img = color.astype(np.float32) * gain.astype(np.float32)
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        img += rng.normal(0.0, self.read_noise, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """Binary dilation by a (2·radius + 1)² square."""
    import cv2

    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def incidence_angles(rays: np.ndarray, normals: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """(M,) angle (rad) between each ray and the surface normal it hits (0 = head-on); 0 where no hit."""
    d = rays[:, 3:].astype(np.float64)
    n = normals.astype(np.float64)
    cos = np.abs(np.einsum("ij,ij->i", d, n)) / np.maximum(
        np.linalg.norm(d, axis=1) * np.linalg.norm(n, axis=1), 1e-12
    )
    return np.where(hit, np.arccos(np.clip(cos, 0.0, 1.0)), 0.0)


def interpolate_pose(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Pose a fraction t of the way from a to b (translation lerp, rotation slerp)."""
    from scipy.spatial.transform import Rotation, Slerp

    out = np.eye(4)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))
    out[:3, :3] = slerp([t]).as_matrix()[0]
    out[:3, 3] = (1 - t) * a[:3, 3] + t * b[:3, 3]
    return out


def make_sensor(name: str | None, depth_lag: float = 0.0) -> KinectSensor | None:
    """The named sensor model (None / "" / "clean": the exact renderer)."""
    from search3d_rec.errors import InputError

    if name in (None, "", "clean", "none"):
        if depth_lag:
            raise InputError("synthetic depth_lag needs a sensor model; add sensor=kinect")
        return None
    if name not in SENSORS:
        raise InputError(f"unknown synthetic sensor {name!r}; choose one of: clean, {', '.join(SENSORS)}")
    if not 0 <= depth_lag <= 5:
        raise InputError(f"synthetic depth_lag must be between 0 and 5 frames, got {depth_lag}")
    return KinectSensor(depth_lag=float(depth_lag))
