"""Image and depth encoders for the writers: JPEG/PNG, depth metres → millimetres, compressedDepth
(PNG or RVL, 16UC1 or inverse-depth 32FC1) as compressed_depth_image_transport writes it."""

from __future__ import annotations

import struct

import cv2
import numpy as np

from loaders.robotlog.decode import COMPRESSED_DEPTH_HEADER
from search3d_rec.errors import InputError

# --- ROS 2 message definitions (rosbag2 "ros2msg" concatenation) -------------------------------


# --- codecs ------------------------------------------------------------------------------------


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(image: np.ndarray, level: int = 1) -> bytes:
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


MAX_DEPTH_MM = 65535  # the largest uint16: 65.535 m


def depth_mm_and_dropped(depth_m: np.ndarray, max_m: float | None = None) -> tuple[np.ndarray, int]:
    """`depth_to_mm`, and how many pixels with a real depth (finite, > 0) it wrote as 0 for being beyond
    the range."""
    mm = np.rint(np.asarray(depth_m, dtype=np.float64) * 1000.0)  # exact product, then nearest mm
    limit = MAX_DEPTH_MM if max_m is None else min(MAX_DEPTH_MM, float(max_m) * 1000.0)
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(mm)
        valid = finite & (mm > 0) & (mm <= limit)
        dropped = int(np.count_nonzero(finite & (mm > limit)))
    return np.where(valid, mm, 0).astype(np.uint16), dropped


def depth_to_mm(depth_m: np.ndarray, max_m: float | None = None) -> np.ndarray:
    """Depth in metres → uint16 millimetres, the one rule every writer uses.

    Rounded to the nearest millimetre (halves to even); 0 (invalid) where the depth is not finite, rounds
    to ≤ 0 mm, or rounds beyond the range: `max_m` when given, else 65.535 m (what uint16 holds)."""
    return depth_mm_and_dropped(depth_m, max_m)[0]


def inverse_depth_quantise(depth_m: np.ndarray, depth_max: float = 10.0, z0: float = 100.0):
    """(q uint16, A, B) with q = A/depth + B below depth_max, 0 elsewhere (compressedDepth 32FC1)."""
    a = np.float32(z0 * (z0 + 1.0))
    b = np.float32(1.0 - a / depth_max)
    depth = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0) & (depth < depth_max)
    q = np.zeros(depth.shape, np.uint16)
    q[valid] = np.clip(a / depth[valid] + b, 0, 65535).astype(np.uint16)
    return q, float(a), float(b)


def rvl_encode(values: np.ndarray) -> bytes:
    """RVL-encode uint16 values (row-major), the inverse of `loaders.robotlog.decode.rvl_decode`."""
    v = np.asarray(values, dtype=np.uint16).ravel()
    if v.size == 0:
        return b""
    nonzero = v != 0
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(nonzero.astype(np.int8))) + 1, [v.size]])
    lengths = list(np.diff(bounds))
    if nonzero[0]:
        lengths.insert(0, 0)  # runs alternate zeros, non-zeros, starting with zeros
    if len(lengths) % 2:
        lengths.append(0)
    zeros, counts = np.array(lengths[0::2], np.int64), np.array(lengths[1::2], np.int64)
    signed = v[nonzero].astype(np.int16).astype(np.int64)  # the reference codec works on int16
    delta = signed - np.concatenate([[0], signed[:-1]])
    zigzag = (delta << 1) ^ (delta >> 63)
    header_at = 2 * np.arange(len(zeros)) + np.concatenate([[0], np.cumsum(counts)[:-1]])
    seq = np.empty(2 * len(zeros) + len(zigzag), np.int64)
    is_delta = np.ones(len(seq), bool)
    is_delta[header_at] = is_delta[header_at + 1] = False
    seq[header_at], seq[header_at + 1], seq[is_delta] = zeros, counts, zigzag
    n_nibbles = np.ones(len(seq), np.int64)
    for shift in range(3, 33, 3):
        n_nibbles += (seq >> shift) > 0
    rep = np.repeat(seq, n_nibbles)
    k = np.arange(len(rep)) - np.repeat(np.cumsum(n_nibbles) - n_nibbles, n_nibbles)
    nibbles = ((rep >> (3 * k)) & 7) | np.where(k < np.repeat(n_nibbles, n_nibbles) - 1, 8, 0)
    nibbles = np.concatenate([nibbles, np.zeros(-len(nibbles) % 8, np.int64)]).reshape(-1, 8)
    words = (nibbles << np.arange(28, -1, -4)).sum(axis=1).astype("<u4")
    return words.tobytes()


def encode_compressed_depth(
    depth_m: np.ndarray,
    encoding: str = "16UC1",
    codec: str = "png",
    depth_max: float = 10.0,
    z0: float = 100.0,
) -> tuple[bytes, str]:
    """(data, format) of a compressedDepth message, as compressed_depth_image_transport writes it."""
    if encoding == "16UC1":
        q = depth_to_mm(depth_m, depth_max)
        a = b = 0.0
    elif encoding == "32FC1":
        q, a, b = inverse_depth_quantise(depth_m, depth_max, z0)
    else:
        raise InputError(f"compressedDepth supports 16UC1 and 32FC1, not {encoding!r}")
    if codec == "png":
        payload = encode_png(q)
    elif codec == "rvl":
        payload = struct.pack("<II", q.shape[1], q.shape[0]) + rvl_encode(q)
    else:
        raise InputError(f"compressed_depth must be None, 'png' or 'rvl', not {codec!r}")
    return COMPRESSED_DEPTH_HEADER.pack(0, a, b) + payload, f"{encoding}; compressedDepth {codec}"
