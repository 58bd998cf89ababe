"""Which way is up: the gravity direction of a scan, in the input's world frame.

Inputs disagree on their world frame. ScanNet-style meshes are Z-up; camera-first worlds (Redwood/ICL
folders, TUM, a KISS-ICP or COLMAP trajectory) are the first camera's frame, where "up" is the camera's −y.
The method itself works in the input frame; only the display (and anyone who wants a floor) needs `up`.

Estimate, in order:
1. **floor** — the largest structure plane (`objects.planes.find_structure_planes`) whose normal is within
   `max_tilt_deg` of the cameras' up and which lies below the cameras; `up` is its normal, pointing at them.
   Without cameras: the lowest large plane facing ±Z (a mesh without a trajectory is assumed Z-ish-up).
2. **cameras** — no floor: the cameras' mean up (−image +y, i.e. minus the second column of the rotation).
3. **default** — neither: +Z.

A result within `snap_deg` of +Z is reported as exactly +Z with source "z-up input" (the input already is
gravity-aligned, so nothing is rotated). Pure numpy plus the plane finder; no recorder or loader imports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from search3d_rec.objects.planes import Plane, PlaneSearch, search_planes
from search3d_rec.scan import Mesh

Z_UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Gravity:
    """`up` (unit, input world frame), how it was found, and the structure planes that were considered."""

    up: np.ndarray
    source: str  # "floor" | "cameras" | "z-up input" | "default"
    planes: list[Plane] = field(default_factory=list)
    floor: Plane | None = None
    search: PlaneSearch | None = None  # the plane search behind it, for the object step to reuse

    def rotation(self) -> np.ndarray:
        """3×3 rotation taking input-frame vectors to a frame whose +Z is `up` (identity for Z-up input)."""
        return rotation_to_z(self.up)

    def as_dict(self) -> dict:
        """`{"up": [x, y, z], "up_source": ...}` for summaries and JSON."""
        return {"up": [round(float(v), 6) for v in self.up], "up_source": self.source}


def camera_up(cam_to_world: Sequence[np.ndarray | None]) -> np.ndarray | None:
    """Mean camera up (−y of each OpenCV camera, in world coordinates), unit; None without usable poses."""
    ups = [-np.asarray(T, np.float64)[:3, 1] for T in cam_to_world if T is not None]
    if not ups:
        return None
    mean = np.mean(ups, axis=0)
    norm = np.linalg.norm(mean)
    return mean / norm if norm > 1e-6 else None


def estimate_up(
    mesh: Mesh | None,
    cam_to_world: Sequence[np.ndarray | None] = (),
    *,
    samples: int = 20000,
    plane_distance: float = 0.03,
    min_plane_extent: float = 1.0,
    max_tilt_deg: float = 35.0,
    snap_deg: float = 2.0,
    seed: int = 0,
) -> Gravity:
    """Up from the floor plane, else the cameras, else +Z (see module docstring)."""
    prior = camera_up(cam_to_world)
    centres = np.asarray([np.asarray(T)[:3, 3] for T in cam_to_world if T is not None], np.float64)
    planes: list[Plane] = []
    floor = search = None
    if mesh is not None and mesh.num_vertices >= 3 and len(mesh.faces):
        search = search_planes(mesh, samples, seed, plane_distance, min_plane_extent)
        planes = search.planes
        floor = _floor(search.points, planes, prior, centres, plane_distance, max_tilt_deg)
    if floor is not None:
        up, source = floor.normal, "floor"
    elif prior is not None:
        up, source = prior, "cameras"
    else:
        up, source = Z_UP.copy(), "default"
    if source != "default" and angle_deg(up, Z_UP) <= snap_deg:
        up, source = Z_UP.copy(), "z-up input"
    return Gravity(np.asarray(up, np.float64), source, planes, floor, search)


def _floor(
    points: np.ndarray,
    planes: list[Plane],
    prior: np.ndarray | None,
    centres: np.ndarray,
    distance: float,
    max_tilt_deg: float,
) -> Plane | None:
    """The largest horizontal-ish structure plane below the cameras, its normal pointing up (at them)."""
    reference = Z_UP if prior is None else prior
    best, best_area = None, 0
    for p in planes:
        if not p.structural:
            continue
        normal, offset = p.normal, p.offset
        if normal @ reference < 0:
            normal, offset = -normal, -offset
        if angle_deg(normal, reference) > max_tilt_deg:
            continue
        if len(centres):
            above = float(np.median(centres @ normal + offset))
        else:  # no cameras: the floor lies below the middle of the scene
            above = float(np.median(points @ normal + offset))
        if above <= 0:
            continue
        area = int(np.count_nonzero(np.abs(points @ p.normal + p.offset) <= distance))
        if area > best_area:
            best, best_area = Plane(normal, offset, True, "floor"), area
    return best


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees."""
    cos = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """The smallest rotation R with R @ up = +Z (Rodrigues; a half turn about X when up = −Z)."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    axis = np.cross(u, Z_UP)
    s, c = np.linalg.norm(axis), float(u @ Z_UP)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)
