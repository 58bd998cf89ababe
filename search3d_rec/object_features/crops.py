"""Multi-level crops around an object's visible pixels (paper step 4, §3.3).

Boxes are exclusive: x2 = max column + 1, y2 = max row + 1. Level l grows each side by
floor(ratio·w)·l and floor(ratio·h)·l, clipped to the image; level 0 is the tight box.
"""

from __future__ import annotations

import numpy as np

from search3d_rec.errors import InputError


def crop_boxes(
    x1: int, y1: int, x2: int, y2: int, W: int, H: int, levels: int = 3, ratio: float = 0.1
) -> np.ndarray:
    """(levels, 4) int32 boxes [x1, y1, x2, y2] for levels 0..levels−1 (§3.3)."""
    if levels < 1 or ratio < 0:
        raise InputError(f"crop levels must be >= 1 and ratio >= 0 (got {levels}, {ratio})")
    if not (0 <= x1 < x2 <= W and 0 <= y1 < y2 <= H):
        raise InputError(f"crop box ({x1}, {y1}, {x2}, {y2}) is empty or outside a {W}x{H} image")
    w, h = x2 - x1, y2 - y1
    base_x, base_y = int(np.floor(ratio * w)), int(np.floor(ratio * h))
    out = np.empty((levels, 4), dtype=np.int32)
    for level in range(levels):
        ex, ey = base_x * level, base_y * level
        out[level] = (max(0, x1 - ex), max(0, y1 - ey), min(W, x2 + ex), min(H, y2 + ey))
    return out


def box_from_pixels(linear_pixels: np.ndarray, W: int) -> np.ndarray:
    """Exclusive box (x1, y1, x2, y2) of linear pixel indices v·W + u."""
    pix = np.asarray(linear_pixels, dtype=np.int64).reshape(-1)
    if pix.size == 0:
        raise InputError("cannot take the box of an empty pixel set")
    col, row = pix % W, pix // W
    return np.array([col.min(), row.min(), col.max() + 1, row.max() + 1], dtype=np.int32)


def cut(image: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The image inside an exclusive box, as a contiguous copy."""
    x1, y1, x2, y2 = (int(b) for b in box)
    if not (0 <= x1 < x2 <= image.shape[1] and 0 <= y1 < y2 <= image.shape[0]):
        raise InputError(f"crop box ({x1}, {y1}, {x2}, {y2}) is empty or outside the image {image.shape[:2]}")
    return np.ascontiguousarray(image[y1:y2, x1:x2])
