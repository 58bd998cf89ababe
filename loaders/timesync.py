"""Time synchronisation shared by the loaders: nearest-unique stamp association (TUM `associate.py` rules)."""

from __future__ import annotations

import numpy as np


def associate(a: np.ndarray, b: np.ndarray, tolerance: float) -> list[tuple[int, int]]:
    """Pairs (i, j) with |a[i] − b[j]| < tolerance, chosen greedily by |Δt|, each index used once; sorted by i.

    Works on float seconds or integer nanoseconds alike (integer stamps stay exact).
    """
    a, b = np.asarray(a), np.asarray(b)
    order = np.argsort(b, kind="stable")
    bs = b[order]
    candidates = []
    for i, t in enumerate(a):
        lo, hi = np.searchsorted(bs, t - tolerance, "right"), np.searchsorted(bs, t + tolerance, "left")
        candidates.extend((abs(bs[k] - t), i, int(order[k])) for k in range(lo, hi))
    candidates.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)
