"""Procedural solid textures: albedo as a function of a 3D point in the part's texture frame.

A texture is evaluated wherever colour is needed — at mesh vertices (for `Mesh.colors`) and again at every
ray hit when rendering — so images carry detail finer than the mesh. `footprint` is the size in metres of
the area one sample stands for; patterns finer than a few footprints fade out instead of aliasing.

Textures are scalar numba functions (one sample at a time, compiled once and cached on disk), so the
renderer can fuse texturing and shading into one parallel loop over pixels.
Numba's on-disk cache of that loop (render.py) does not notice edits here: after changing a texture,
delete `loaders/synthetic/__pycache__/*.nb[ic]`.
"""

from __future__ import annotations

import numba
import numpy as np

from loaders.synthetic.catalog import MATERIALS

_LATTICE_MASK = 63  # the noise lattice is 64³ and tiles
LATTICE = np.random.default_rng(12345).random((64, 64, 64)).astype(np.float32)

# Material codes (indices into MATERIALS) used inside the compiled functions.
WOOD, METAL, FABRIC, LEATHER, PLASTIC, MARBLE, GLASS, PAPER, PLASTER = range(9)
assert MATERIALS == ["wood", "metal", "fabric", "leather", "plastic", "marble", "glass", "paper", "plaster"]

# Surface patterns beyond the material's own (structure): plain, floor planks, floor tiles.
PATTERN_PLAIN, PATTERN_PLANKS, PATTERN_TILES = 0, 1, 2

# How glossy each material looks under the renderer's highlight (0 = matte).
SPECULAR: dict[str, float] = {
    "wood": 0.08,
    "metal": 0.45,
    "fabric": 0.0,
    "leather": 0.18,
    "plastic": 0.25,
    "marble": 0.3,
    "glass": 0.6,
    "paper": 0.02,
    "plaster": 0.0,
}

_jit = numba.njit(cache=True, fastmath=True)


@_jit
def noise(lat, x, y, z):
    """Smooth value noise in [0, 1] with unit feature size (smoothstep-interpolated lattice)."""
    fx, fy, fz = np.floor(x), np.floor(y), np.floor(z)
    ix, iy, iz = int(fx), int(fy), int(fz)
    tx, ty, tz = x - fx, y - fy, z - fz
    tx, ty, tz = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty), tz * tz * (3 - 2 * tz)
    m = _LATTICE_MASK
    x0, x1, y0, y1, z0, z1 = ix & m, (ix + 1) & m, iy & m, (iy + 1) & m, iz & m, (iz + 1) & m
    c00 = lat[x0, y0, z0] + (lat[x1, y0, z0] - lat[x0, y0, z0]) * tx
    c10 = lat[x0, y1, z0] + (lat[x1, y1, z0] - lat[x0, y1, z0]) * tx
    c01 = lat[x0, y0, z1] + (lat[x1, y0, z1] - lat[x0, y0, z1]) * tx
    c11 = lat[x0, y1, z1] + (lat[x1, y1, z1] - lat[x0, y1, z1]) * tx
    c0 = c00 + (c10 - c00) * ty
    c1 = c01 + (c11 - c01) * ty
    return c0 + (c1 - c0) * tz


@_jit
def fbm2(lat, x, y, z):
    """Two octaves of noise, in [0, 1]."""
    return (2.0 * noise(lat, x, y, z) + noise(lat, 2 * x + 7.3, 2 * y + 7.3, 2 * z + 7.3)) / 3.0


@_jit
def fade(period, footprint):
    """1 where a pattern of this period is well resolved, 0 where it would alias."""
    return min(max((period / max(footprint, 1e-6) - 2.0) / 2.0, 0.0), 1.0)


@_jit
def detail(lat, x, y, z, footprint, sx, sy, sz, period):
    """Zero-mean noise at scale (sx, sy, sz) cycles per metre, faded by footprint (skipped when invisible)."""
    w = fade(period, footprint)
    if w <= 0.0:
        return 0.0
    return (noise(lat, x * sx, y * sy, z * sz) - 0.5) * w


@_jit
def line_coverage(distance, half_width, footprint):
    """Fraction of a sample of size `footprint` covered by a line of `half_width` at `distance` (box filter)."""
    fp = max(footprint, 1e-6)
    return min(max((half_width + fp / 2 - distance) / fp, 0.0), 1.0) * min(1.0, 2 * half_width / fp)


@_jit
def hash01(i, j):
    """Deterministic random number in [0, 1) for an integer cell (i, j)."""
    h = (np.int64(i) * 73856093) ^ (np.int64(j) * 19349663) ^ 0x5BD1E995
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@_jit
def wood(lat, x, y, z, fp):
    """Growth rings around an axis parallel to x, warped by noise, plus fine fibres along the grain."""
    warp = fbm2(lat, x * 1.5, y * 6.0, z * 6.0)
    r = np.sqrt(y * y + 1.69 * z * z) * 28.0 + 2.5 * warp
    rings = np.abs(np.sin(np.pi * r)) ** 0.6
    tone = 0.78 + 0.2 * rings * fade(1 / 28.0, fp) + 0.1 * (warp - 0.5)
    return tone + 0.24 * detail(lat, x, y, z, fp, 3.0, 160.0, 160.0, 1 / 160.0)


@_jit
def metal(lat, x, y, z, fp):
    """Brushed streaks along x at two scales (the coarse ones survive in small crops) and broad sheen bands."""
    streaks = 0.28 * detail(lat, x, y, z, fp, 4.0, 400.0, 400.0, 1 / 400.0)
    coarse = 0.3 * detail(lat, x, y, z, fp, 1.5, 30.0, 30.0, 1 / 30.0)
    bands = 0.16 * (noise(lat, 0.7 * x, 4 * y, 4 * z) - 0.5)
    return 0.92 + streaks + coarse + bands


@_jit
def fabric(lat, x, y, z, fp):
    """A thread grid (warp and weft) with heathered colour mottling."""
    period = 0.006
    weave = 0.0
    w = fade(period, fp)
    if w > 0.0:
        a = 2 * np.pi / period
        weave = (
            (
                np.sin(a * x) * np.sin(a * y + 1)
                + np.sin(a * y) * np.sin(a * z + 2)
                + np.sin(a * z) * np.sin(a * x + 3)
            )
            / 1.5
            * w
        )
    mottle = fbm2(lat, 12 * x, 12 * y, 12 * z)
    # Slubs: thread-like streaks along each axis (cross-hatched on any surface), coarse enough to survive
    # in a small crop — what tells upholstery from leather and plastic at a few metres.
    slubs = (
        detail(lat, x, y, z, fp, 3.0, 28.0, 28.0, 1 / 28.0)
        + detail(lat, x + 5.3, y + 5.3, z + 5.3, fp, 28.0, 3.0, 28.0, 1 / 28.0)
        + detail(lat, x + 9.1, y + 9.1, z + 9.1, fp, 28.0, 28.0, 3.0, 1 / 28.0)
    )
    return (
        0.9
        + 0.12 * weave
        + 0.22 * (mottle - 0.5)
        + 0.16 * detail(lat, x, y, z, fp, 90.0, 90.0, 90.0, 1 / 90.0)
        + 0.22 * slubs
    )


@_jit
def leather(lat, x, y, z, fp):
    """Pebbled grain, a network of dark creases a few centimetres apart (contour lines of noise) and a
    soft patina."""
    n = noise(lat, 11 * x + 3.1, 11 * y + 3.1, 11 * z + 3.1)
    crease = max(1.0 - abs(n - 0.5) * 14.0, 0.0) * fade(1 / 11.0, fp)
    grain = 0.2 * detail(lat, x, y, z, fp, 250.0, 250.0, 250.0, 1 / 250.0)
    return 0.93 + grain - 0.3 * crease + 0.2 * (fbm2(lat, 4 * x, 4 * y, 4 * z) - 0.5)


@_jit
def plastic(lat, x, y, z, fp):
    """Almost uniform, with faint moulding texture."""
    return (
        0.97
        + 0.03 * detail(lat, x, y, z, fp, 80.0, 80.0, 80.0, 1 / 80.0)
        + 0.04 * (noise(lat, 3 * x, 3 * y, 3 * z) - 0.5)
    )


@_jit
def marble(lat, x, y, z, fp):
    """Turbulent veins, as contrast (below 1 = vein) so that dark marble can get light veins."""
    turbulence = (
        4 * noise(lat, 2.5 * x, 2.5 * y, 2.5 * z)
        + 2 * noise(lat, 5 * x + 7.3, 5 * y, 5 * z)
        + noise(lat, 10 * x, 10 * y + 3.7, 10 * z)
    ) / 7.0
    v = np.sin(6.0 * x + 3.5 * y + 2.0 * z + 9.0 * turbulence)
    veins = (1.0 - abs(v)) ** 10
    return 1.0 - 0.45 * veins * fade(0.01, fp) + 0.1 * (turbulence - 0.5)


@_jit
def glass(lat, x, y, z, fp):
    """A dark pane with faint smudges and a broad reflection gradient."""
    return (
        0.85
        + 0.35 * (fbm2(lat, 1.2 * x, 1.2 * y, 1.2 * z) - 0.5)
        + 0.1 * detail(lat, x, y, z, fp, 40.0, 40.0, 40.0, 1 / 40.0)
    )


@_jit
def paper(lat, x, y, z, fp):
    """Matte board with a little fibre noise."""
    return (
        0.95
        + 0.16 * detail(lat, x, y, z, fp, 120.0, 120.0, 120.0, 1 / 120.0)
        + 0.06 * (noise(lat, 6 * x, 6 * y, 6 * z) - 0.5)
    )


@_jit
def plaster(lat, x, y, z, fp):
    """Painted wall: faint roller marks and fine grain."""
    return (
        0.96
        + 0.05 * (fbm2(lat, 3 * x, 3 * y, 3 * z) - 0.5)
        + 0.08 * detail(lat, x, y, z, fp, 150.0, 150.0, 150.0, 1 / 150.0)
    )


@_jit
def albedo_sample(lat, material, pattern, r, g, b, x, y, z, fp):
    """RGB albedo in [0, 1] of one sample: material code, pattern, base colour, texture coords, footprint."""
    tone = 1.0
    if pattern == PATTERN_PLANKS:  # floor planks along x, staggered rows, thin dark seams
        width, length = 0.16, 1.2
        row = np.floor(y / width)
        u = x + row * 0.37 * length
        col = np.floor(u / length)
        rand = hash01(row, col)
        fy, fu = y / width - row, u / length - col
        seam = line_coverage(min(min(fy, 1 - fy) * width, min(fu, 1 - fu) * length), 0.0012, fp)
        tone = (0.85 + 0.3 * rand) * (1.0 - 0.45 * seam)
        x, y, z = x + 5 * rand, y + 3 * rand, z + 7 * rand
    elif pattern == PATTERN_TILES:  # square tiles with light grout
        size = 0.5
        i, j = np.floor(x / size), np.floor(y / size)
        rand = hash01(i, j)
        fu, fv = x / size - i, y / size - j
        grout = line_coverage(min(min(fu, 1 - fu), min(fv, 1 - fv)) * size, 0.0025, fp)
        tone = (0.95 + 0.1 * rand) * (1.0 - grout) + 1.15 * grout
        x, y, z = x + 11 * rand, y + 5 * rand, z + 3 * rand
    if material == WOOD:
        t = wood(lat, x, y, z, fp)
    elif material == METAL:
        t = metal(lat, x, y, z, fp)
    elif material == FABRIC:
        t = fabric(lat, x, y, z, fp)
    elif material == LEATHER:
        t = leather(lat, x, y, z, fp)
    elif material == PLASTIC:
        t = plastic(lat, x, y, z, fp)
    elif material == MARBLE:
        t = marble(lat, x, y, z, fp)
    elif material == GLASS:
        t = glass(lat, x, y, z, fp)
    elif material == PAPER:
        t = paper(lat, x, y, z, fp)
    else:
        t = plaster(lat, x, y, z, fp)
    t *= tone
    if material == MARBLE and (r + g + b) < 0.9:  # dark stone: veins lighten instead of darken
        lift = (1.0 - t) * 0.9
        return min(max(r + lift, 0.0), 1.0), min(max(g + lift, 0.0), 1.0), min(max(b + lift, 0.0), 1.0)
    # On dark colours a multiplicative texture vanishes (black leather would look like black plastic);
    # real dark surfaces show their grain as lighter sheen, so part of the contrast is added instead.
    lift = 0.8 * max(1.0 - (r + g + b) / 0.9, 0.0) * abs(t - 1.0)
    return (
        min(max(r * t + lift, 0.0), 1.0),
        min(max(g * t + lift, 0.0), 1.0),
        min(max(b * t + lift, 0.0), 1.0),
    )


@numba.njit(cache=True, fastmath=True)  # once per scene (vertex colours): serial compiles faster
def _albedo_many(lat, material, base_rgb, q, pattern, footprint, out):
    for m in range(len(q)):
        out[m, 0], out[m, 1], out[m, 2] = albedo_sample(
            lat,
            material[m],
            pattern[m],
            base_rgb[m, 0],
            base_rgb[m, 1],
            base_rgb[m, 2],
            q[m, 0],
            q[m, 1],
            q[m, 2],
            footprint[m],
        )


def albedo(
    material: np.ndarray, base_rgb: np.ndarray, q: np.ndarray, pattern: np.ndarray, footprint: np.ndarray
) -> np.ndarray:
    """RGB albedo (M, 3) float32 in [0, 1] of M samples: material codes, base colours (M, 3), texture
    coordinates (M, 3) in metres, pattern codes and footprints (M,)."""
    out = np.empty((len(q), 3), np.float32)
    _albedo_many(
        LATTICE,
        np.ascontiguousarray(material, np.int64),
        np.ascontiguousarray(base_rgb, np.float32),
        np.ascontiguousarray(q, np.float32),
        np.ascontiguousarray(pattern, np.int64),
        np.ascontiguousarray(footprint, np.float32),
        out,
    )
    return out
