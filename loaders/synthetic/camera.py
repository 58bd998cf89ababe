"""Camera model and trajectory: a hand-held walk around the room at human height, looking across it.

The camera walks one loop of an ellipse about 1 m inside the walls at 1.4–1.6 m height, looking across
the room at a blend of the object centres on the far side, panning left and right; the view direction is
low-pass filtered along the loop. Every object is seen, free-standing ones from several sides. Coverage
comes first: 120 frames give steps under ~11 cm and ~7°, fewer frames proportionally larger ones.
Poses are cam_to_world in OpenCV axes (x right, y down, z forward), world z up.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from loaders.synthetic.layout import CAMERA_MARGIN

MIN_CLEARANCE = 0.3  # metres between the camera and any surface
MIN_TARGET_DISTANCE = 1.6  # metres from the camera to the look-at point it is given


def intrinsics(width: int, height: int) -> np.ndarray:
    """Pinhole K like a consumer RGB-D sensor (fx = fy = 0.9·width, ~58° horizontal field of view)."""
    f = 0.9 * width
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


_WORLD_UP = np.array([0.0, 0.0, 1.0])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = _WORLD_UP) -> np.ndarray:
    """cam_to_world 4×4 of a camera at `eye` looking at `target`, no roll (OpenCV axes, world z up)."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, down, forward], axis=1)
    pose[:3, 3] = eye
    return pose


def _object_targets(
    eye: np.ndarray, s_look: np.ndarray, centre: np.ndarray, objects: np.ndarray, fallback: np.ndarray
) -> np.ndarray:
    """Look-at points: a blend of object centres around the viewing direction, favouring objects at
    least ~1.5 m from the camera; the resulting view direction is then smoothed along the loop."""
    frames = len(s_look)
    if len(objects):
        theta = np.arctan2(objects[:, 1] - centre[1], objects[:, 0] - centre[0])
        weight = np.exp(4.0 * np.cos(theta[None, :] - s_look[:, None]))  # (frames, objects)
        distance = np.linalg.norm(objects[None, :, :2] - eye[:, None, :2], axis=2)
        weight = weight / (1.0 + np.exp(-(distance - 1.5) / 0.25))
        weight = np.concatenate([weight, np.full((frames, 1), 0.5)], axis=1)
        points = np.concatenate(
            [np.broadcast_to(objects, (frames, *objects.shape)), fallback[:, None]], axis=1
        )
        target = np.einsum("fo,foc->fc", weight, points) / weight.sum(1, keepdims=True)
    else:
        target = fallback
    return _smooth_view(eye, target)


def _smooth_view(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Targets re-placed along a smoothed viewing direction: yaw and pitch are low-pass filtered along the
    closed loop (yaw after removing its net turn), so the camera turns gradually."""
    from scipy.ndimage import gaussian_filter1d

    frames = len(eye)
    offset = target - eye
    yaw = np.unwrap(np.arctan2(offset[:, 1], offset[:, 0]))
    pitch = np.arctan2(offset[:, 2], np.linalg.norm(offset[:, :2], axis=1))
    if frames > 3:
        turn = np.round((yaw[-1] - yaw[0]) / (2 * np.pi)) * 2 * np.pi  # net turn of a closed loop
        trend = turn * np.arange(frames) / frames
        sigma = max(frames / 15, 0.5)
        yaw = gaussian_filter1d(yaw - trend, sigma, mode="wrap") + trend
        pitch = gaussian_filter1d(pitch, sigma, mode="wrap")
    direction = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)], axis=1)
    return eye + MIN_TARGET_DISTANCE * direction


def _loop(
    size,
    frames: int,
    centre: np.ndarray,
    radii: np.ndarray,
    phase: np.ndarray,
    direction: float,
    objects: np.ndarray,
):
    """Eye positions and look-at targets of one walk along an ellipse (arrays (frames, 3))."""
    sx, sy, _ = size
    s = phase[0] + direction * 2 * np.pi * np.arange(frames) / max(frames, 1)
    eye = np.stack(
        [
            centre[0] + radii[0] * np.cos(s),
            centre[1] + radii[1] * np.sin(s),
            1.5 + 0.08 * np.sin(2 * s + phase[1]),
        ],
        axis=1,
    )
    look = s + np.pi + 0.4 * np.sin(2 * s + phase[2])
    reach = np.array([sx / 2 - 0.5, sy / 2 - 0.5])
    far_point = np.stack(
        [
            sx / 2 + reach[0] * np.cos(look),
            sy / 2 + reach[1] * np.sin(look),
            0.6 + 0.15 * np.sin(2 * s + phase[3]),
        ],
        axis=1,
    )
    return eye, _object_targets(eye, look, np.array([sx / 2, sy / 2]), objects, far_point)


def look_at_trajectory(
    size: tuple[float, float, float],
    frames: int,
    rng: np.random.Generator,
    object_centres: np.ndarray,
    distance: Callable[[np.ndarray], np.ndarray],
) -> list[np.ndarray]:
    """Camera poses for `frames` frames looking at the objects (centres (K, 3)); the loop shrinks until it
    keeps MIN_CLEARANCE from all surfaces."""
    sx, sy, _ = size
    centre = np.array([sx / 2, sy / 2]) + rng.uniform(-0.1, 0.1, 2)
    radii = np.maximum(np.array([sx / 2, sy / 2]) - CAMERA_MARGIN, 0.35)
    phase = rng.uniform(0, 2 * np.pi, 4)
    direction = float(rng.choice([-1.0, 1.0]))
    best, best_clearance = None, -1.0
    for shrink in (1.0, 0.85, 0.7, 0.55, 0.4):
        eye, target = _loop(size, frames, centre, radii * shrink, phase, direction, object_centres)
        clearance = float(distance(eye).min())
        if clearance > best_clearance:
            best, best_clearance = (eye, target), clearance
        if clearance >= MIN_CLEARANCE:
            break
    eye, target = best
    return [look_at(e, t) for e, t in zip(eye, target, strict=True)]


def perturb_poses(poses: list[np.ndarray], sigma: float, rng: np.random.Generator) -> list[np.ndarray]:
    """Poses with independent noise: translation N(0, sigma) metres, rotation N(0, sigma) radians per axis."""
    from scipy.spatial.transform import Rotation

    out = []
    for pose in poses:
        noisy = pose.copy()
        if sigma > 0:
            noisy[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, sigma, 3)).as_matrix() @ pose[:3, :3]
            noisy[:3, 3] = pose[:3, 3] + rng.normal(0.0, sigma, 3)
        out.append(noisy)
    return out
