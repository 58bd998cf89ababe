"""Procedural solid textures: albedo as a function of a 3D point in the part's texture frame.

A texture is evaluated wherever colour is needed — at mesh vertices (for `Mesh.colors`) and again at every
ray hit when rendering — so images carry detail finer than the mesh. `footprint` is the size in metres of
the area one sample stands for; patterns finer than a few footprints fade out instead of aliasing.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates

from loaders.synthetic.catalog import MATERIALS

_LATTICE_SIZE = 64
_LATTICE = np.random.default_rng(12345).random((_LATTICE_SIZE,) * 3).astype(np.float32)

# Surface patterns beyond the material's own (structure): plain, floor planks, floor tiles.
PATTERN_PLAIN, PATTERN_PLANKS, PATTERN_TILES = 0, 1, 2

# How glossy each material looks under the renderer's highlight (0 = matte).
SPECULAR: dict[str, float] = {
    "wood": 0.08, "metal": 0.45, "fabric": 0.0, "leather": 0.18, "plastic": 0.25, "marble": 0.3,
    "glass": 0.6, "paper": 0.02, "plaster": 0.0,
}


def noise(p: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1] with unit feature size, tiling every 64 units; p is (M, 3)."""
    return map_coordinates(_LATTICE, np.asarray(p, np.float32).T, order=1, mode="grid-wrap", output=np.float32)


def fbm(p: np.ndarray, octaves: int = 2) -> np.ndarray:
    """Fractal sum of noise octaves, in [0, 1]."""
    total, weight, norm = np.zeros(len(p), np.float32), 1.0, 0.0
    for k in range(octaves):
        total += weight * noise(p * (2.0**k) + 7.3 * k)
        norm += weight
        weight *= 0.5
    return total / norm


def fade(period: float, footprint: np.ndarray) -> np.ndarray:
    """1 where a pattern of this period is well resolved, 0 where it would alias."""
    return np.clip((period / np.maximum(footprint, 1e-6) - 2.0) / 2.0, 0.0, 1.0).astype(np.float32)


def detail(q: np.ndarray, footprint: np.ndarray, scale, period: float) -> np.ndarray:
    """Zero-mean noise at `scale` (cycles per metre, per axis), faded by footprint; only computed where seen."""
    weight = fade(period, footprint)
    out = np.zeros(len(q), np.float32)
    idx = np.flatnonzero(weight > 0)
    if len(idx):
        out[idx] = (noise(q[idx] * np.asarray(scale, np.float32)) - 0.5) * weight[idx]
    return out


def _hash01(*ints: np.ndarray) -> np.ndarray:
    """Deterministic per-cell random numbers in [0, 1) from integer cell coordinates."""
    h = np.full(ints[0].shape, 1469598103934665603, dtype=np.uint64)
    for v in ints:
        h = (h ^ v.astype(np.int64).astype(np.uint64)) * np.uint64(1099511628211)
        h ^= h >> np.uint64(29)
    return ((h % np.uint64(1 << 24)).astype(np.float64) / float(1 << 24)).astype(np.float32)


def wood(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Growth rings around an axis parallel to x, warped by noise, plus fine fibres along the grain."""
    warp = fbm(q * np.array([1.5, 6.0, 6.0], np.float32))
    r = np.hypot(q[:, 1], q[:, 2] * 1.3) * 28.0 + 2.5 * warp
    rings = np.abs(np.sin(np.pi * r)) ** 0.6
    tone = 0.78 + 0.2 * rings * fade(1 / 28.0, footprint) + 0.1 * (warp - 0.5)
    return tone + 0.24 * detail(q, footprint, (3.0, 160.0, 160.0), 1 / 160.0)


def metal(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Brushed streaks along x and a faint large-scale sheen variation."""
    streaks = 0.28 * detail(q, footprint, (4.0, 400.0, 400.0), 1 / 400.0)
    return 0.92 + streaks + 0.2 * detail(q, footprint, (2.0, 60.0, 60.0), 1 / 60.0) + 0.1 * (noise(q * 2) - 0.5)


def fabric(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """A thread grid (warp and weft) with heathered colour mottling."""
    period = 0.006
    weight = fade(period, footprint)
    weave = np.zeros(len(q), np.float32)
    idx = np.flatnonzero(weight > 0)
    if len(idx):
        a = np.float32(2 * np.pi / period)
        x, y, z = (q[idx, k] * a for k in range(3))
        weave[idx] = (np.sin(x) * np.sin(y + 1) + np.sin(y) * np.sin(z + 2) + np.sin(z) * np.sin(x + 3)) / 1.5 * weight[idx]
    return 0.9 + 0.12 * weave + 0.16 * (fbm(q * 12.0) - 0.5) + 0.16 * detail(q, footprint, (90.0,) * 3, 1 / 90.0)


def leather(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Pebbled grain with faint darker creases and soft patina."""
    crease = 1.0 - 2.0 * np.abs(detail(q + 3.1, footprint, (45.0,) * 3, 1 / 45.0))
    return (0.9 + 0.2 * detail(q, footprint, (250.0,) * 3, 1 / 250.0) - 0.1 * crease**8
            + 0.14 * (fbm(q * 4.0) - 0.5))


def plastic(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Almost uniform, with faint moulding texture."""
    return 0.97 + 0.08 * detail(q, footprint, (80.0,) * 3, 1 / 80.0) + 0.04 * (noise(q * 3) - 0.5)


def marble(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Turbulent veins; returned as contrast (below 1 = vein) so dark marble can get light veins."""
    turbulence = fbm(q * 2.5, octaves=3)
    v = np.sin(q @ np.array([6.0, 3.5, 2.0], np.float32) + 9.0 * turbulence)
    veins = (1.0 - np.abs(v)) ** 10
    return 1.0 - 0.45 * veins * fade(0.01, footprint) + 0.1 * (turbulence - 0.5)


def glass(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """A dark pane with faint smudges and a broad reflection gradient."""
    return 0.85 + 0.35 * (fbm(q * 1.2) - 0.5) + 0.1 * detail(q, footprint, (40.0,) * 3, 1 / 40.0)


def paper(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Matte board with a little fibre noise."""
    return 0.95 + 0.16 * detail(q, footprint, (120.0,) * 3, 1 / 120.0) + 0.06 * (noise(q * 6.0) - 0.5)


def plaster(q: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Painted wall: faint roller marks and fine grain."""
    return 0.96 + 0.05 * (fbm(q * 3.0) - 0.5) + 0.08 * detail(q, footprint, (150.0,) * 3, 1 / 150.0)


TEXTURES = {
    "wood": wood, "metal": metal, "fabric": fabric, "leather": leather, "plastic": plastic, "marble": marble,
    "glass": glass, "paper": paper, "plaster": plaster,
}
assert list(TEXTURES) == MATERIALS


def line_coverage(distance: np.ndarray, half_width: float, footprint: np.ndarray) -> np.ndarray:
    """Fraction of a sample of size `footprint` covered by a line of `half_width` at `distance` (box filter)."""
    fp = np.maximum(footprint, 1e-6)
    return np.clip((half_width + fp / 2 - distance) / fp, 0.0, 1.0) * np.minimum(1.0, 2 * half_width / fp)


def _planks(q: np.ndarray, footprint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Floor planks along x: a per-plank tone and grain shift, and dark seams. Returns (q', tone)."""
    width, length = 0.16, 1.2
    row = np.floor(q[:, 1] / width)
    x = q[:, 0] + row * 0.37 * length
    col = np.floor(x / length)
    rand = _hash01(row, col)
    shifted = q + np.stack([rand * 5.0, rand * 3.0, rand * 7.0], axis=1)
    seam_u = np.minimum(q[:, 1] / width - row, 1 - (q[:, 1] / width - row)) * width
    seam_v = np.minimum(x / length - col, 1 - (x / length - col)) * length
    seam = line_coverage(np.minimum(seam_u, seam_v), 0.0012, footprint)
    return shifted, (0.85 + 0.3 * rand) * (1.0 - 0.45 * seam)


def _tiles(q: np.ndarray, footprint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Square floor tiles with light grout lines. Returns (q', tone)."""
    size = 0.5
    i, j = np.floor(q[:, 0] / size), np.floor(q[:, 1] / size)
    rand = _hash01(i, j)
    fu, fv = q[:, 0] / size - i, q[:, 1] / size - j
    edge = np.minimum.reduce([fu, 1 - fu, fv, 1 - fv]) * size
    grout = line_coverage(edge, 0.0025, footprint)
    shifted = q + np.stack([rand * 11.0, rand * 5.0, rand * 3.0], axis=1)
    return shifted, (0.95 + 0.1 * rand) * (1.0 - grout) + 1.15 * grout


def albedo(material: np.ndarray, base_rgb: np.ndarray, q: np.ndarray, pattern: np.ndarray,
           footprint: np.ndarray) -> np.ndarray:
    """RGB albedo in [0, 1] for M samples: material index, base colour (M, 3), texture coords (M, 3)."""
    tone = np.ones(len(q), np.float32)
    q = np.array(q, np.float32)
    for code, fn in ((PATTERN_PLANKS, _planks), (PATTERN_TILES, _tiles)):
        sel = np.flatnonzero(pattern == code)
        if len(sel):
            q[sel], tone[sel] = fn(q[sel], footprint[sel])
    out = np.empty((len(q), 3), np.float32)
    for index, name in enumerate(MATERIALS):
        sel = np.flatnonzero(material == index)
        if not len(sel):
            continue
        t = TEXTURES[name](q[sel], footprint[sel]) * tone[sel]
        rgb = base_rgb[sel] * t[:, None]
        if name == "marble":  # dark stone: veins lighten instead of darken
            dark = base_rgb[sel].mean(axis=1) < 0.3
            rgb[dark] = base_rgb[sel][dark] + (1.0 - t[dark, None]) * 0.9
        out[sel] = rgb
    return np.clip(out, 0.0, 1.0)
