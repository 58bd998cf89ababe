"""Union-find passes of the mesh Felzenszwalb segmentation (ScanNet Segmentator rules), compiled with numba.

`felzenszwalb` runs the main pass (join two components when the edge weight is within both thresholds,
then τ = w + k/size) and the small-segment pass over edges already sorted by weight; `relabel_dense`
numbers the resulting roots by first vertex in one pass.
"""

from __future__ import annotations

import numba
import numpy as np

# Union-find state, one row per vertex so that a root's fields share a cache line.
_PARENT, _RANK, _SIZE, _TAU = 0, 1, 2, 3


@numba.njit(cache=True)
def _find(state: np.ndarray, x: int) -> int:
    """Root of x, halving the path on the way (every node then points to its grandparent).

    The Segmentator compresses only the queried node; roots depend only on the joins (union by rank),
    never on how paths are compressed, so the partition and its root ids are the same, with shorter walks.
    """
    while state[x, _PARENT] != x:
        state[x, _PARENT] = state[state[x, _PARENT], _PARENT]
        x = state[x, _PARENT]
    return x


@numba.njit(cache=True)
def _join(state: np.ndarray, x: int, y: int) -> int:
    """Union by rank of two roots: y becomes the parent unless x has the higher rank; returns the new root."""
    if state[x, _RANK] > state[y, _RANK]:
        state[y, _PARENT] = x
        state[x, _SIZE] += state[y, _SIZE]
        return x
    state[x, _PARENT] = y
    state[y, _SIZE] += state[x, _SIZE]
    if state[x, _RANK] == state[y, _RANK]:
        state[y, _RANK] += 1
    return y


@numba.njit(cache=True)
def _join_if_small(state: np.ndarray, x: int, y: int, min_vertices: int) -> None:
    """The small-segment rule for one edge: join its components if either has < min_vertices."""
    ra = _find(state, x)
    rb = _find(state, y)
    if ra != rb and (state[ra, _SIZE] < min_vertices or state[rb, _SIZE] < min_vertices):
        _join(state, ra, rb)


def felzenszwalb(
    num_vertices: int, ea: np.ndarray, eb: np.ndarray, w: np.ndarray, k: float, min_vertices: int
) -> np.ndarray:
    """Root vertex of every vertex after both passes over edges (ea, eb, w) sorted by w (`_passes`).
    Work arrays are numpy's (huge pages where the kernel offers them: fewer faults on fresh memory)."""
    state = np.empty((num_vertices, 4), dtype=np.int32)
    unjoined = np.empty((2, ea.shape[0]), dtype=np.int32)
    roots = np.empty(num_vertices, dtype=np.int32)
    _passes(ea, eb, w, np.float32(k), int(min_vertices), state, unjoined, roots)
    return roots


@numba.njit(cache=True)
def _passes(
    ea: np.ndarray,
    eb: np.ndarray,
    w: np.ndarray,
    kf: np.float32,
    min_vertices: int,
    state: np.ndarray,
    unjoined: np.ndarray,
    roots: np.ndarray,
) -> None:
    """Main pass with τ = w + k/size, then the small-segment pass, over edges (ea, eb, w) sorted by w.

    Two shortcuts that leave every join as it was: the main pass stops at the first edge heavier than
    every τ ever set (no later edge can pass the threshold test, and τ changes only on a join), and the
    small-segment pass visits only the edges that could still join — those the main pass saw between two
    components without joining them (kept as those components' roots, shorter to walk from), then the
    edges after the stop. An edge whose ends were already in one component stays inside one."""
    num_vertices = state.shape[0]  # rows: parent, rank, size, τ (float32 bits)
    tau = state.view(np.float32)[:, _TAU]
    for v in range(num_vertices):
        state[v, _PARENT] = v
        state[v, _RANK] = 0
        state[v, _SIZE] = 1
        tau[v] = kf
    m = ea.shape[0]
    ca, cb = unjoined[0], unjoined[1]  # roots of the edges left unjoined by the main pass
    left = 0
    max_tau = kf
    stop = m
    for i in range(m):
        wi = w[i]
        if wi > max_tau:
            stop = i
            break
        ra = _find(state, ea[i])
        rb = _find(state, eb[i])
        if ra != rb:
            if wi <= tau[ra] and wi <= tau[rb]:
                r = _join(state, ra, rb)
                t = wi + kf / np.float32(state[r, _SIZE])
                tau[r] = t
                max_tau = max(max_tau, t)
            else:
                ca[left] = ra
                cb[left] = rb
                left += 1
    for i in range(left):
        _join_if_small(state, ca[i], cb[i], min_vertices)
    for i in range(stop, m):
        _join_if_small(state, ea[i], eb[i], min_vertices)
    for v in range(num_vertices):
        roots[v] = _find(state, v)


@numba.njit(cache=True)
def relabel_dense(labels: np.ndarray, number: np.ndarray, out: np.ndarray) -> None:
    """`parts.relabel_by_first_vertex` for labels in 0..len(number)−1 into `out`, in one pass: a label's
    number is assigned when its first vertex is met (`number` starts all −1)."""
    count = 0
    for v in range(labels.shape[0]):
        x = labels[v]
        if number[x] < 0:
            number[x] = count
            count += 1
        out[v] = number[x]
