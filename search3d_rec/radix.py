"""Stable radix sort of graph edges by float32 weight, carrying both endpoints (compiled with numba).

Both Felzenszwalb segmentations (mesh parts and 2D regions) walk their edges in ascending weight, ties in
edge order. Sorting (key, packed endpoints) together gives that order as contiguous arrays in four
streaming passes, instead of an argsort followed by three random-access gathers.
"""

from __future__ import annotations

import numba
import numpy as np

RADIX_BITS = 8  # 4 passes of 256 buckets


@numba.njit(cache=True, nogil=True)
def float_keys(w: np.ndarray) -> np.ndarray:
    """uint32 keys whose unsigned order is the float32 order of `w` (sign bit flipped for w ≥ 0, all bits
    for w < 0); +inf sorts after every finite weight."""
    bits = w.view(np.uint32)
    keys = np.empty(bits.shape[0], dtype=np.uint32)
    for i in range(bits.shape[0]):
        b = bits[i]
        keys[i] = ~b if b >> np.uint32(31) else b | np.uint32(0x80000000)
    return keys


@numba.njit(cache=True, nogil=True)
def sort_edges_by_weight(
    w: np.ndarray, ea: np.ndarray, eb: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, w) sorted by w ascending, ties in input order (LSD radix sort, stable); int32 endpoints."""
    m = w.shape[0]
    keys = float_keys(w)
    ends = np.empty(m, dtype=np.int64)
    for i in range(m):
        ends[i] = (np.int64(ea[i]) << 32) | np.int64(eb[i])
    keys2 = np.empty_like(keys)
    ends2 = np.empty_like(ends)
    buckets = 1 << RADIX_BITS
    mask = np.uint32(buckets - 1)
    for p in range(32 // RADIX_BITS):
        shift = np.uint32(p * RADIX_BITS)
        start = np.zeros(buckets + 1, dtype=np.int64)
        for i in range(m):
            start[((keys[i] >> shift) & mask) + 1] += 1
        if start.max() == m:  # every key has the same digit here: the pass would not move anything
            continue
        for d in range(buckets):
            start[d + 1] += start[d]
        for i in range(m):
            d = (keys[i] >> shift) & mask
            t = start[d]
            start[d] = t + 1
            keys2[t] = keys[i]
            ends2[t] = ends[i]
        keys, keys2 = keys2, keys
        ends, ends2 = ends2, ends
    sa = np.empty(m, dtype=np.int32)
    sb = np.empty(m, dtype=np.int32)
    ws = np.empty(m, dtype=np.uint32)
    for i in range(m):
        sa[i] = ends[i] >> 32
        sb[i] = ends[i] & 0xFFFFFFFF
        k = keys[i]
        ws[i] = k & np.uint32(0x7FFFFFFF) if k >> np.uint32(31) else ~k
    return sa, sb, ws.view(np.float32)
