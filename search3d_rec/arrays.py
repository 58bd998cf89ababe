"""Small array helpers shared by every step (one rule each, so results never depend on which copy ran)."""

from __future__ import annotations

import functools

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


@functools.cache
def _thread_pools():
    """The process's thread pools, inspected once (inspecting them costs milliseconds)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def single_blas_thread():
    """Context manager limiting BLAS to one thread. For products too small to share (a query against a
    table: waiting for a second thread turned 0.2 ms into ~30 ms on a busy machine) and for work that runs
    beside another busy thread (the demo network while the 2D segmenter runs: 2 BLAS threads spinning
    against it made segment features 1.4x slower)."""
    return _thread_pools().limit(limits=1, user_api="blas")
