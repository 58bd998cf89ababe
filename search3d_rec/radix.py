"""Stable radix sort of graph edges by float32 weight, carrying both endpoints (compiled with numba).

Both Felzenszwalb segmentations (mesh parts and 2D regions) walk their edges in ascending weight, ties in
edge order. Sorting (key, packed endpoints) together gives that order as contiguous arrays in streaming
passes, instead of an argsort followed by three random-access gathers. Keys are sorted by 8-bit digits
(four scatter passes; a digit that is the same for every key is skipped; 11-bit digits, three passes,
measured slower: 2048 write streams per pass thrash the caches), the histograms of all digits are counted
in one read, the last pass writes the output arrays, and the input can be cut into chunks that scatter in
parallel: chunk c writes each bucket after chunks 0..c−1, so the order — a stable sort's, hence unique —
does not depend on the number of chunks.
"""

from __future__ import annotations

import numba
import numpy as np

import search3d_rec.numba_threads  # noqa: F401  (a thread-safe layer; see the module)

RADIX_BITS = 8
BUCKETS = 1 << RADIX_BITS
PASSES = (32 + RADIX_BITS - 1) // RADIX_BITS


@numba.njit(cache=True, nogil=True)
def order_key(bits: np.uint32) -> np.uint32:
    """uint32 key whose unsigned order is the float32 order of the weight with these bits (sign bit
    flipped for w ≥ 0, all bits for w < 0); +inf sorts after every finite weight."""
    return ~bits if bits >> np.uint32(31) else bits | np.uint32(0x80000000)


@numba.njit(cache=True, nogil=True)
def key_bits(key: np.uint32) -> np.uint32:
    """The float32 bits `order_key` was computed from."""
    return key & np.uint32(0x7FFFFFFF) if key >> np.uint32(31) else ~key


@numba.njit(cache=True, nogil=True)
def float_keys(w: np.ndarray) -> np.ndarray:
    """`order_key` of every weight of a float32 array."""
    bits = w.view(np.uint32)
    keys = np.empty(bits.shape[0], dtype=np.uint32)
    for i in range(bits.shape[0]):
        keys[i] = order_key(bits[i])
    return keys


@numba.njit(cache=True, nogil=True)
def chunk_bounds(m: int, chunks: int) -> np.ndarray:
    """Start of each of `chunks` near-equal slices of 0..m, and m at the end ((chunks + 1,) int64)."""
    bounds = np.empty(chunks + 1, dtype=np.int64)
    for c in range(chunks + 1):
        bounds[c] = m * c // chunks
    return bounds


@numba.njit(cache=True, nogil=True)
def count_digits(hist: np.ndarray, c: int, key: np.uint32) -> None:
    """Add one key to chunk c's histograms of every digit (hist: (chunks, PASSES, BUCKETS))."""
    mask = np.uint32(BUCKETS - 1)
    for p in range(PASSES):
        hist[c, p, (key >> np.uint32(p * RADIX_BITS)) & mask] += 1


@numba.njit(cache=True, nogil=True, parallel=True)
def _histograms(keys: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    chunks = bounds.shape[0] - 1
    hist = np.zeros((chunks, PASSES, BUCKETS), dtype=np.int64)
    for c in numba.prange(chunks):
        for i in range(bounds[c], bounds[c + 1]):
            count_digits(hist, c, keys[i])
    return hist


@numba.njit(cache=True, nogil=True, parallel=True)
def _digit_histograms(keys: np.ndarray, bounds: np.ndarray, shift: int) -> np.ndarray:
    """(chunks, BUCKETS) counts of one digit per chunk, for a pass after the first has moved the keys."""
    chunks = bounds.shape[0] - 1
    hist = np.zeros((chunks, BUCKETS), dtype=np.int64)
    mask = np.uint32(BUCKETS - 1)
    for c in numba.prange(chunks):
        for i in range(bounds[c], bounds[c + 1]):
            hist[c, (keys[i] >> np.uint32(shift)) & mask] += 1
    return hist


@numba.njit(cache=True, nogil=True)
def _chunk_offsets(hist: np.ndarray) -> np.ndarray:
    """Where each chunk's first key of each bucket goes (hist: (chunks, BUCKETS) counts of one digit)."""
    chunks = hist.shape[0]
    offsets = np.empty((chunks, BUCKETS), dtype=np.int64)
    t = 0
    for d in range(BUCKETS):
        for c in range(chunks):
            offsets[c, d] = t
            t += hist[c, d]
    return offsets


@numba.njit(cache=True, nogil=True, inline="always")
def _claim_slot(cursor: np.ndarray, key, shift: int) -> int:
    """The output position of `key` in this pass: its digit's cursor, which then moves on by one."""
    d = (key >> np.uint32(shift)) & np.uint32(BUCKETS - 1)
    t = cursor[d]
    cursor[d] = t + 1
    return t


@numba.njit(cache=True, nogil=True)
def _scatter_range(
    keys: np.ndarray,
    ends: np.ndarray,
    out_keys: np.ndarray,
    out_ends: np.ndarray,
    shift: int,
    cursor: np.ndarray,
    lo: int,
    hi: int,
) -> None:
    """Move keys[lo:hi] (and their endpoints) to their buckets' cursors, advancing the cursors."""
    for i in range(lo, hi):
        k = keys[i]
        t = _claim_slot(cursor, k, shift)
        out_keys[t] = k
        out_ends[t] = ends[i]


@numba.njit(cache=True, nogil=True)
def _scatter_unpack_range(
    keys: np.ndarray,
    ends: np.ndarray,
    sa: np.ndarray,
    sb: np.ndarray,
    ws: np.ndarray,
    shift: int,
    cursor: np.ndarray,
    lo: int,
    hi: int,
) -> None:
    """The last pass, writing the endpoints and float32 weight bits straight to their output arrays."""
    for i in range(lo, hi):
        k = keys[i]
        t = _claim_slot(cursor, k, shift)
        e = ends[i]
        sa[t] = e >> 32
        sb[t] = e & 0xFFFFFFFF
        ws[t] = key_bits(k)


@numba.njit(cache=True, nogil=True, parallel=True)
def _scatter(
    keys: np.ndarray,
    ends: np.ndarray,
    out_keys: np.ndarray,
    out_ends: np.ndarray,
    shift: int,
    offsets: np.ndarray,
    bounds: np.ndarray,
) -> None:
    for c in numba.prange(bounds.shape[0] - 1):
        _scatter_range(keys, ends, out_keys, out_ends, shift, offsets[c], bounds[c], bounds[c + 1])


@numba.njit(cache=True, nogil=True, parallel=True)
def _scatter_unpack(
    keys: np.ndarray,
    ends: np.ndarray,
    sa: np.ndarray,
    sb: np.ndarray,
    ws: np.ndarray,
    shift: int,
    offsets: np.ndarray,
    bounds: np.ndarray,
) -> None:
    for c in numba.prange(bounds.shape[0] - 1):
        _scatter_unpack_range(keys, ends, sa, sb, ws, shift, offsets[c], bounds[c], bounds[c + 1])


@numba.njit(cache=True, nogil=True, parallel=True)
def _unpack(keys: np.ndarray, ends: np.ndarray, sa: np.ndarray, sb: np.ndarray, ws: np.ndarray) -> None:
    for i in numba.prange(keys.shape[0]):
        e = ends[i]
        sa[i] = e >> 32
        sb[i] = e & 0xFFFFFFFF
        ws[i] = key_bits(keys[i])


@numba.njit(cache=True, nogil=True)
def sort_keyed_edges(
    keys: np.ndarray,
    ends: np.ndarray,
    keys2: np.ndarray,
    ends2: np.ndarray,
    hist: np.ndarray,
    bounds: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, w) sorted by key, ties in input order, from `order_key` keys, endpoints packed as a << 32 | b
    and the digit histograms of the chunks `bounds` delimits (`count_digits`); keys2 and ends2 are work
    buffers of the same shapes. Both pairs are overwritten: the results are views into one of them (the
    last pass writes a, b and w where its input is not), so sorting needs no memory beyond the two pairs.
    With one chunk the first histograms serve every pass; with more, later passes recount their chunks."""
    m = keys.shape[0]
    totals = hist.sum(axis=0)  # (PASSES, BUCKETS), the same in every order of the keys
    moving = [p for p in range(PASSES) if totals[p].max() < m]  # a constant digit moves nothing
    halves = ends2.view(np.int32)
    sa, sb, ws = halves[:m], halves[m:], keys2
    if len(moving) == 0:
        _unpack(keys, ends, sa, sb, ws)
        return sa, sb, ws.view(np.float32)
    for j in range(len(moving)):
        shift = moving[j] * RADIX_BITS
        if j == 0 or hist.shape[0] == 1:  # the chunks still hold the keys the histograms counted
            offsets = _chunk_offsets(hist[:, moving[j]])
        else:
            offsets = _chunk_offsets(_digit_histograms(keys, bounds, shift))
        if j == len(moving) - 1:
            halves = ends2.view(np.int32)
            sa, sb, ws = halves[:m], halves[m:], keys2
            _scatter_unpack(keys, ends, sa, sb, ws, shift, offsets, bounds)
        else:
            _scatter(keys, ends, keys2, ends2, shift, offsets, bounds)
            keys, keys2 = keys2, keys
            ends, ends2 = ends2, ends
    return sa, sb, ws.view(np.float32)


@numba.njit(cache=True, nogil=True)
def sort_edges_by_weight(
    w: np.ndarray, ea: np.ndarray, eb: np.ndarray, chunks: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, w) sorted by w ascending, ties in input order (LSD radix sort, stable); int32 endpoints.
    `chunks` > 1 scatters that many slices in parallel (same result)."""
    m = w.shape[0]
    keys = float_keys(w)
    ends = np.empty(m, dtype=np.int64)
    for i in range(m):
        ends[i] = (np.int64(ea[i]) << 32) | np.int64(eb[i])
    bounds = chunk_bounds(m, max(1, min(chunks, m)))
    hist = _histograms(keys, bounds)
    return sort_keyed_edges(keys, ends, np.empty_like(keys), np.empty_like(ends), hist, bounds)
