"""Encoding arrays for Rerun: JPEG colour, 16-bit PNG depth, crop mosaics, mesh normals and per-id boxes."""

from __future__ import annotations

import cv2
import numpy as np
import rerun as rr

from search3d_rec.scan import Mesh

MAX_MOSAIC = 15  # crops per object mosaic
TILE = 96  # mosaic tile size (px)


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """Area-weighted vertex normals (N, 3) float32 (zero for unreferenced vertices)."""
    v, f = mesh.vertices, mesh.faces
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    fn = np.stack(
        [
            e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
            e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
            e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0],
        ],
        axis=1,
    )
    n = np.zeros(v.shape, np.float64)
    for corner in range(3):
        for axis in range(3):
            n[:, axis] += np.bincount(f[:, corner], weights=fn[:, axis], minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(norm > 0, norm, 1.0)).astype(np.float32)


def id_boxes(vertices: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned boxes of the vertices of each id ≥ 0: (ids, mins, maxs)."""
    ids = np.asarray(ids)
    keep = np.flatnonzero(ids >= 0)
    if not len(keep):
        return np.zeros(0, int), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    order = keep[np.argsort(ids[keep], kind="stable")]
    uniq, starts = np.unique(ids[order], return_index=True)
    pts = vertices[order]
    return uniq, np.minimum.reduceat(pts, starts), np.maximum.reduceat(pts, starts)


def encode_jpeg(rgb: np.ndarray, quality: int) -> rr.EncodedImage:
    """RGB uint8 → JPEG EncodedImage (cv2 is faster here than `rr.Image(...).compress`)."""
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")


def encode_depth_png(depth: np.ndarray) -> rr.EncodedDepthImage:
    """Depth (m, float32) → 16-bit PNG in millimetres (0 stays invalid; clipped at 65.5 m)."""
    mm = np.clip(np.nan_to_num(depth) * 1000.0 + 0.5, 0, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", mm)
    if not ok:
        raise ValueError("PNG encoding failed")
    return rr.EncodedDepthImage(buf.tobytes(), media_type="image/png", meter=1000.0)


def crop_mosaic(crops: list[np.ndarray], boxes: np.ndarray) -> np.ndarray:
    """Up to MAX_MOSAIC crops letterboxed into TILE×TILE tiles, 5 per row, captioned 'f<frame> L<level>'."""
    crops = crops[:MAX_MOSAIC]
    cols = min(5, len(crops))
    rows = -(-len(crops) // cols)
    mosaic = np.zeros((rows * TILE, cols * TILE, 3), np.uint8)
    for i, crop in enumerate(crops):
        tile = _letterbox(np.asarray(crop, dtype=np.uint8))
        if i < len(boxes):
            caption = f"f{int(boxes[i, 0])} L{int(boxes[i, 1])}"
            cv2.putText(tile, caption, (2, TILE - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (255, 255, 0), 1)
        r, c = divmod(i, cols)
        mosaic[r * TILE : (r + 1) * TILE, c * TILE : (c + 1) * TILE] = tile
    return mosaic


def _letterbox(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    h, w = img.shape[:2]
    tile = np.zeros((TILE, TILE, 3), np.uint8)
    if h == 0 or w == 0:
        return tile
    s = TILE / max(h, w)
    nh, nw = max(1, round(h * s)), max(1, round(w * s))
    small = cv2.resize(img[..., :3], (nw, nh), interpolation=cv2.INTER_AREA)
    y, x = (TILE - nh) // 2, (TILE - nw) // 2
    tile[y : y + nh, x : x + nw] = small
    return tile


def same_mesh(a: Mesh, b: Mesh) -> bool:
    """The same vertices and faces (so one logged geometry serves both)."""
    if a is b:
        return True
    return (
        a.vertices.shape == b.vertices.shape
        and a.faces.shape == b.faces.shape
        and (np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces))
    )
