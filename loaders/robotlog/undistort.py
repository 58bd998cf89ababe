"""Pixel geometry for camera images: lens undistortion maps, resizing, and depth registration into
another camera. Pure functions over numpy arrays."""

from __future__ import annotations

import cv2
import numpy as np

from search3d_rec.errors import InputError

# --- geometry ----------------------------------------------------------------------------------


def undistort_maps(K: np.ndarray, D: np.ndarray, model: str, size: tuple[int, int], new_K: np.ndarray):
    """(map1, map2) for cv2.remap that undistort an image of `size` (W, H) into the pinhole `new_K`."""
    D = np.asarray(D, dtype=np.float64)
    if model in ("equidistant", "kannala_brandt", "fisheye"):
        return cv2.fisheye.initUndistortRectifyMap(K, D[:4], np.eye(3), new_K, size, cv2.CV_32FC1)
    if model in ("plumb_bob", "rational_polynomial", ""):
        return cv2.initUndistortRectifyMap(K, D, None, new_K, size, cv2.CV_32FC1)
    if model == "inverse_brown_conrady":  # librealsense: the polynomial maps distorted → undistorted
        return _inverse_brown_conrady_maps(K, D, size, new_K)
    raise InputError(
        f"unsupported distortion model {model!r}; supported: plumb_bob, rational_polynomial, equidistant, "
        "inverse_brown_conrady"
    )


def _inverse_brown_conrady_maps(K: np.ndarray, D: np.ndarray, size: tuple[int, int], new_K: np.ndarray):
    """Maps for a camera whose Brown polynomial takes distorted normalised points to undistorted ones
    (librealsense's "Inverse Brown Conrady"): the distorted point of each output pixel is the one the
    polynomial sends onto it, which `cv2.undistortPoints` solves for (it inverts that very polynomial)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x = (u - new_K[0, 2]) / new_K[0, 0]
    y = (v - new_K[1, 2]) / new_K[1, 1]
    pixels = np.stack([K[0, 0] * x + K[0, 2], K[1, 1] * y + K[1, 2]], -1).reshape(-1, 1, 2)
    distorted = cv2.undistortPoints(pixels, K, np.asarray(D, np.float64)[:5], P=K).reshape(h, w, 2)
    return distorted[..., 0].astype(np.float32), distorted[..., 1].astype(np.float32)


def remap(image: np.ndarray, maps, nearest: bool) -> np.ndarray:
    """Apply undistortion maps; depth uses nearest neighbour so edges never blend."""
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.remap(image, maps[0], maps[1], interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def resize_to(image: np.ndarray, size: tuple[int, int], nearest: bool) -> np.ndarray:
    """Resize to (W, H) (no-op when already that size)."""
    if (image.shape[1], image.shape[0]) == tuple(size):
        return image
    return cv2.resize(image, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def register_depth(
    depth: np.ndarray,
    K_depth: np.ndarray,
    K_target: np.ndarray,
    T_target_depth: np.ndarray,
    size: tuple[int, int],
) -> np.ndarray:
    """Reproject a depth image into another pinhole camera (W, H = size), keeping the nearest surface.

    Each depth pixel covers the box between its projected corners (as librealsense's align does), so
    sub-pixel shifts and upsampling leave no holes.
    """
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    R, t = T_target_depth[:3, :3], T_target_depth[:3, 3:4]

    def corner(offset: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = (u + offset - K_depth[0, 2]) / K_depth[0, 0] * z
        y = (v + offset - K_depth[1, 2]) / K_depth[1, 1] * z
        p = R @ np.stack([x, y, z]) + t
        with np.errstate(divide="ignore", invalid="ignore"):
            return (
                np.floor(K_target[0, 0] * p[0] / p[2] + K_target[0, 2] + 0.5),
                np.floor(K_target[1, 1] * p[1] / p[2] + K_target[1, 2] + 0.5),
                p[2],
            )

    u0, v0, z0 = corner(-0.5)
    u1, v1, z1 = corner(0.5)
    ok = (z0 > 1e-6) & (z1 > 1e-6) & np.isfinite(u0 + u1 + v0 + v1)
    u0, v0, u1, v1 = (np.clip(a[ok], -1, max(size)).astype(np.int64) for a in (u0, v0, u1, v1))
    zt = (0.5 * (z0 + z1))[ok].astype(np.float32)
    u0, u1 = np.minimum(u0, u1), np.maximum(u0, u1)
    v0, v1 = np.minimum(v0, v1), np.maximum(v0, v1)
    out = np.full(size[1] * size[0], np.inf, dtype=np.float32)
    span_u = int(min((u1 - u0).max(initial=0), 8))
    span_v = int(min((v1 - v0).max(initial=0), 8))
    for dv in range(span_v + 1):
        for du in range(span_u + 1):
            uu, vv = u0 + du, v0 + dv
            hit = (uu <= u1) & (vv <= v1) & (uu >= 0) & (uu < size[0]) & (vv >= 0) & (vv < size[1])
            np.minimum.at(out, vv[hit] * size[0] + uu[hit], zt[hit])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(size[1], size[0])
