"""Colours for the recorder: a deterministic id palette, a score colormap and PCA-RGB of features.

Pure numpy (no rerun import), so it is easy to test and reuse.
"""

from __future__ import annotations

import numpy as np

GREY = np.array([128, 128, 128], dtype=np.uint8)

# Viridis sampled at 9 evenly spaced points (a perceptually uniform low → high ramp).
_VIRIDIS = np.array(
    [
        [68, 1, 84],
        [71, 44, 122],
        [59, 81, 139],
        [44, 113, 142],
        [33, 144, 141],
        [39, 173, 129],
        [92, 200, 99],
        [170, 220, 50],
        [253, 231, 37],
    ],
    dtype=np.float64,
)


def palette(n: int) -> np.ndarray:
    """`n` distinct, deterministic RGB colours (uint8, (n, 3)): golden-ratio hues, alternating lightness."""
    i = np.arange(n, dtype=np.float64)
    hue = (i * 0.618033988749895) % 1.0
    sat = 0.65 + 0.25 * ((i // 7) % 2)
    val = 0.95 - 0.25 * ((i // 3) % 2)
    return hsv_to_rgb(hue, sat, val)


def hsv_to_rgb(h: np.ndarray, s: np.ndarray | float, v: np.ndarray | float) -> np.ndarray:
    """Vectorised HSV (all in [0, 1]) → RGB uint8 (n, 3)."""
    h = np.asarray(h, dtype=np.float64)
    s = np.broadcast_to(np.asarray(s, dtype=np.float64), h.shape)
    v = np.broadcast_to(np.asarray(v, dtype=np.float64), h.shape)
    k = (np.array([5.0, 3.0, 1.0])[None, :] + h[:, None] * 6.0) % 6.0
    rgb = v[:, None] - v[:, None] * s[:, None] * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return np.round(rgb * 255.0).astype(np.uint8)


def colormap(values: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Viridis colours (uint8, (n, 3)) of `values` scaled from [lo, hi] (default: their min/max).

    Non-finite values come out grey.
    """
    values = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    out = np.tile(GREY, (values.shape[0], 1))
    if not finite.any():
        return out
    lo = float(values[finite].min()) if lo is None else lo
    hi = float(values[finite].max()) if hi is None else hi
    t = np.clip((values[finite] - lo) / max(hi - lo, 1e-12), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i0 = np.minimum(np.floor(t).astype(int), len(_VIRIDIS) - 2)
    frac = (t - i0)[:, None]
    out[finite] = np.round(_VIRIDIS[i0] * (1.0 - frac) + _VIRIDIS[i0 + 1] * frac).astype(np.uint8)
    return out


def pca_rgb(features: np.ndarray) -> np.ndarray:
    """One RGB colour (uint8, (n, 3)) per feature row: PCA to 3 components, min-max scaled per component.

    Only rows with a non-zero norm take part (zero rows — never observed — come out grey). Each
    component's sign is fixed so its largest-magnitude loading is positive, so the colours do not flip
    between runs. Fewer than 3 usable components leave the remaining channels at mid-grey.
    """
    features = np.asarray(features, dtype=np.float64)
    out = np.tile(GREY, (features.shape[0], 1))
    present = np.linalg.norm(features, axis=1) > 0 if features.ndim == 2 else np.zeros(0, bool)
    if present.sum() < 2:
        return out
    x = features[present] - features[present].mean(axis=0)
    comps = top_components(x, 3)
    signs = np.sign(comps[np.arange(len(comps)), np.abs(comps).argmax(axis=1)])
    comps = comps * np.where(signs == 0, 1.0, signs)[:, None]
    proj = x @ comps.T
    rgb = np.full((proj.shape[0], 3), 0.5)
    span = proj.max(axis=0) - proj.min(axis=0)
    ok = span > 1e-12
    rgb[:, : proj.shape[1]][:, ok] = (proj[:, ok] - proj.min(axis=0)[ok]) / span[ok]
    out[present] = np.round(rgb * 255.0).astype(np.uint8)
    return out


def top_components(x: np.ndarray, k: int, block: int = 8, iterations: int = 5) -> np.ndarray:
    """The top-`k` principal directions (k, D) of centred rows `x` by seeded subspace iteration.

    Only thin matrix products and LAPACK calls on tiny matrices: a full SVD or eigh of a 100 × 100 or
    larger matrix is fast alone but crawls when BLAS threads compete for busy cores. Exact when the rank
    of `x` is at most `block`; otherwise accurate for the decaying spectra of real features.
    """
    block = min(block, *x.shape)
    y = x @ np.random.default_rng(0).standard_normal((x.shape[1], block))
    for _ in range(iterations):
        y, _ = np.linalg.qr(y)
        y = x @ (x.T @ y)
    q, _ = np.linalg.qr(y)
    b = q.T @ x  # (block, D): x's rows projected on the subspace
    w, u = np.linalg.eigh(b @ b.T)
    dirs = u[:, np.argsort(w)[::-1][:k]].T @ b
    norms = np.linalg.norm(dirs, axis=1, keepdims=True)
    return dirs / np.where(norms > 0, norms, 1.0)


def per_vertex(ids: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Colours (N, 3) of per-vertex `ids` looked up in `table` (k, 3); ids outside the table are grey."""
    ids = np.asarray(ids)
    ok = (ids >= 0) & (ids < len(table))
    out = np.tile(GREY, (ids.shape[0], 1))
    out[ok] = table[ids[ok]]
    return out


def rgba32(rgb: np.ndarray) -> np.ndarray:
    """RGB uint8 (N, 3) packed as 0xRRGGBBAA uint32 (N,): what Rerun stores, packed here much faster."""
    c = np.asarray(rgb, dtype=np.uint32)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | np.uint32(255)
