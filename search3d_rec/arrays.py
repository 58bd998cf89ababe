"""Small array helpers shared by every step (one rule each, so results never depend on which copy ran)."""

from __future__ import annotations

import numpy as np

# Rows whose L2 norm is at most this are "no direction" and become zero rather than noise blown up to unit
# length (a fused feature of a segment no view saw is all zeros; its cosine with anything must be 0).
ZERO_NORM = 1e-12


def normalize_rows(x: np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """Rows of `x` (n, D) scaled to unit L2 length, as `dtype`; rows with norm ≤ ZERO_NORM become zero.

    Normalises in float64 so that float16 inputs (the scene file) and float32 inputs agree.
    """
    x = np.asarray(x, dtype=np.float64)
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    out = np.divide(x, norm, out=np.zeros_like(x), where=norm > ZERO_NORM)
    return np.ascontiguousarray(out, dtype=dtype)
