"""The 3D scene as the viewer shows it: gravity frame, default eye, hidden structure, upright boxes, layers.

Pure numpy apart from building archetypes; the planes come from `search3d_rec.gravity.Gravity`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr
from scipy.spatial.transform import Rotation

from recorders.colors import GREY, palette
from search3d_rec.gravity import Gravity, rotation_to_z
from search3d_rec.objects.planes import Plane
from search3d_rec.scan import Mesh

STRUCTURE_GREY = np.array([70, 70, 76], np.float64)  # what dimmed structure fades towards
HORIZONTAL_DEG = 15.0


@dataclass
class SceneFrame:
    """Gravity rotation (input → up=+Z), the default eye and look target in that frame, hidden faces."""

    rotation: np.ndarray  # (3, 3)
    eye: np.ndarray  # (3,) gravity frame
    target: np.ndarray  # (3,) gravity frame
    hidden_faces: np.ndarray  # (F,) bool: ceiling and eye-side wall faces


def scene_frame(
    mesh: Mesh, gravity: Gravity | None, cameras: np.ndarray | None = None, distance: float = 0.06
) -> SceneFrame:
    """Where the viewer looks from, and which structure faces would block that view.

    The eye looks down at ~50° on the middle of the scene's bounds (gravity frame), from the side the
    cameras were on when they stood off-centre (a partial scan is seen as it was captured), else from the
    (−x, −y) corner of a room whose cameras moved around its middle.
    """
    up = np.array([0.0, 0.0, 1.0]) if gravity is None else np.asarray(gravity.up, np.float64)
    R = rotation_to_z(up)
    pts = mesh.vertices.astype(np.float64) @ R.T
    lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)
    size = np.maximum(hi - lo, 1e-3)
    target = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2] + 0.3 * size[2]])
    horizontal = float(np.hypot(size[0], size[1]))
    side = np.array([-0.45, -0.75])
    if cameras is not None and len(cameras):
        offset = (np.asarray(cameras, np.float64) @ R.T).mean(axis=0)[:2] - target[:2]
        if np.linalg.norm(offset) > 0.25 * horizontal:
            side = offset / np.linalg.norm(offset) * np.linalg.norm(side)
    direction = np.array([side[0], side[1], 1.0])
    eye = target + direction / np.linalg.norm(direction) * (0.8 * horizontal + 0.5 * size[2])
    hidden = np.zeros(len(mesh.faces), bool)
    if gravity is not None and len(mesh.faces):
        eye_input = R.T @ eye
        centres = mesh.vertices[mesh.faces].astype(np.float64).mean(axis=1)
        face_pts = mesh.vertices[mesh.faces].astype(np.float64)
        for plane in gravity.planes:
            if plane.structural and _blocks_view(plane, up, eye_input, centres):
                d = np.abs(face_pts @ plane.normal + plane.offset)
                hidden |= (d <= distance).all(axis=1)
    return SceneFrame(R, eye, target, hidden)


def _blocks_view(plane: Plane, up: np.ndarray, eye: np.ndarray, centres: np.ndarray) -> bool:
    """A ceiling (horizontal, above the scene's middle) or a wall with the eye behind it."""
    cos = float(plane.normal @ up)
    side = centres @ plane.normal + plane.offset
    inward = 1.0 if np.median(side) >= 0 else -1.0  # the side most of the surface is on
    if abs(cos) >= np.cos(np.radians(HORIZONTAL_DEG)):
        height = -(plane.offset * np.sign(cos))  # plane height along up
        middle = float(np.median(centres @ up))
        return height > middle
    if abs(cos) <= np.sin(np.radians(HORIZONTAL_DEG)):
        return inward * float(eye @ plane.normal + plane.offset) < 0
    return False


def sub_mesh(mesh: Mesh, faces: np.ndarray) -> Mesh | None:
    """The faces selected by the mask, with only the vertices they use (None when no face)."""
    if not faces.any():
        return None
    f = mesh.faces[faces]
    used, inverse = np.unique(f, return_inverse=True)
    colors = None if mesh.colors is None else mesh.colors[used]
    return Mesh(mesh.vertices[used], inverse.reshape(f.shape).astype(mesh.faces.dtype), colors)


def dim(colors: np.ndarray, keep: float = 0.35) -> np.ndarray:
    """RGB uint8 faded towards the structure grey (`keep` of the original colour)."""
    out = keep * np.asarray(colors, np.float64)[..., :3] + (1 - keep) * STRUCTURE_GREY
    return out.clip(0, 255).astype(np.uint8)


def id_colors(
    ids: np.ndarray, base: np.ndarray | None, keep: float = 0.35, n: int | None = None
) -> np.ndarray:
    """Per-vertex palette colour of `ids` ≥ 0; other vertices dimmed `base` colours (or grey)."""
    ids = np.asarray(ids)
    n = int(ids.max()) + 1 if n is None else n
    table = palette(max(n, 1))
    if base is None:
        out = np.tile(dim(GREY[None], keep), (len(ids), 1))
    else:
        out = dim(base, keep)
    ok = ids >= 0
    out[ok] = table[ids[ok]]
    return out


def upright_boxes(
    vertices: np.ndarray, ids: np.ndarray, rotation: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Boxes of each id ≥ 0 that are axis-aligned in the gravity frame, in input coordinates.

    Returns (ids, centres (input frame), half sizes, quaternions xyzw of the box → input rotation).
    """
    ids = np.asarray(ids)
    keep = np.flatnonzero(ids >= 0)
    if not len(keep):
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4))
    order = keep[np.argsort(ids[keep], kind="stable")]
    uniq, starts = np.unique(ids[order], return_index=True)
    pts = vertices[order].astype(np.float64) @ rotation.T
    lo, hi = np.minimum.reduceat(pts, starts), np.maximum.reduceat(pts, starts)
    centres = ((lo + hi) / 2) @ rotation  # back to the input frame
    quat = Rotation.from_matrix(rotation.T).as_quat()
    return uniq, centres, (hi - lo) / 2, np.tile(quat, (len(uniq), 1))


def boxes3d(
    vertices: np.ndarray, ids: np.ndarray, rotation: np.ndarray, **fields
) -> tuple[np.ndarray, rr.Boxes3D]:
    """Upright Boxes3D of the ids (see `upright_boxes`) and the ids they belong to."""
    uniq, centres, half, quats = upright_boxes(vertices, ids, rotation)
    return uniq, rr.Boxes3D(
        centers=centres.astype(np.float32),
        half_sizes=half.astype(np.float32),
        quaternions=[rr.Quaternion(xyzw=q) for q in quats],
        **fields,
    )


def layer(name: str, rgba: np.ndarray) -> rr.DynamicArchetype:
    """One colour layer of the shared scene mesh: `<name>:vertex_colors` (packed RGBA)."""
    return rr.DynamicArchetype(name, components={"vertex_colors": rr.components.ColorBatch(rgba)})
