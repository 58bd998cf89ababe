"""2D segment backends for segment features (paper step 5, §5.1).

Every backend returns one non-overlapping int32 label map per frame (0 = no region, 1..R regions):

* ``default`` — weight-free Felzenszwalb–Huttenlocher graph segmentation over the 8-connected pixel grid.
  Edge weights add the Lab colour difference, a relative depth jump and the angle between normals
  estimated from depth (via K), so parts that differ in colour/material *or* meet at a crease or depth step
  separate. Search3D uses Semantic-SAM here; this backend needs no weights.
* ``sam:CKPT`` — the segment-anything (or sam2) automatic mask generator with the §5.1 settings, when the
  package is installed and the checkpoint exists.

Shared post-processing (`paint_masks`, `finalize_labels`): masks painted largest-first so smaller ones
overwrite larger ones, regions under 75 px dropped, labels made contiguous. A frame left without any
region becomes one whole-image region and is logged (the release's fallback never fires, §12 #13).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numba
import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.radix import sort_edges_by_weight

log = logging.getLogger("search3d_rec")

MIN_REGION = 75  # px, §5.1


class Segmenter(Protocol):
    name: str

    def __call__(
        self, color: np.ndarray, depth: np.ndarray | None = None, K: np.ndarray | None = None
    ) -> np.ndarray:
        """(H, W) int32 label map, 0 = none, 1..R regions."""
        ...


# --------------------------------------------------------------------------- shared post-processing


def finalize_labels(labels: np.ndarray, min_area: int = MIN_REGION) -> np.ndarray:
    """Drop regions under `min_area` px (label → 0) and relabel the rest 1..R in raster order of first pixel.

    An empty result becomes a single whole-image region (logged).
    """
    labels = np.asarray(labels)
    flat = labels.reshape(-1)
    ids, first, inverse, counts = np.unique(flat, return_index=True, return_inverse=True, return_counts=True)
    keep = (ids > 0) & (counts >= min_area)
    new_ids = np.zeros(ids.size, dtype=np.int32)
    order = np.argsort(first[keep], kind="stable")  # number regions by first appearance
    new_ids[np.flatnonzero(keep)[order]] = np.arange(1, order.size + 1, dtype=np.int32)
    out = new_ids[inverse].reshape(labels.shape)
    if order.size == 0:
        log.info("2D segmentation left no region of >= %d px; using the whole image as one region", min_area)
        out = np.ones(labels.shape, dtype=np.int32)
    return out


def paint_masks(
    masks: Sequence[np.ndarray], shape: tuple[int, int], min_area: int = MIN_REGION
) -> np.ndarray:
    """Boolean masks → non-overlapping label map: largest painted first, so smaller masks overwrite larger."""
    labels = np.zeros(shape, dtype=np.int32)
    areas = np.array([int(np.count_nonzero(m)) for m in masks], dtype=np.int64)
    for rank, i in enumerate(np.argsort(-areas, kind="stable")):
        m = np.asarray(masks[i], dtype=bool)
        if m.shape != tuple(shape):
            raise InputError(f"mask {i} has shape {m.shape}, expected {tuple(shape)}")
        labels[m] = rank + 1
    return finalize_labels(labels, min_area)


def region_purity(labels: np.ndarray, gt: np.ndarray, ignore: int = -1) -> tuple[float, float]:
    """How well regions stay inside one ground-truth segment: (mean over regions, pixel-weighted).

    Purity of a region = share of its pixels carrying its most frequent `gt` id; pixels with label 0 or
    gt == `ignore` are left out.
    """
    m = (labels > 0) & (gt != ignore)
    if not m.any():
        return float("nan"), float("nan")
    _, g = np.unique(gt[m], return_inverse=True)
    _, r = np.unique(labels[m], return_inverse=True)
    counts = np.zeros((r.max() + 1, g.max() + 1), dtype=np.int64)
    np.add.at(counts, (r, g), 1)
    size = counts.sum(1)
    return float((counts.max(1) / size).mean()), float(counts.max(1).sum() / size.sum())


# --------------------------------------------------------------------------- graph segmentation (default)


@numba.njit(cache=True)
def _find(state: np.ndarray, x: int) -> int:
    """Root of x with path halving (roots depend only on the joins, not on how paths are compressed)."""
    while state[x, 0] != x:
        state[x, 0] = state[state[x, 0], 0]
        x = state[x, 0]
    return x


@numba.njit(cache=True)
def _join(state: np.ndarray, a: int, b: int) -> int:
    """Union by rank of roots a and b (b wins ties); returns the new root."""
    if state[a, 1] > state[b, 1]:
        a, b = b, a
    state[a, 0] = b
    state[b, 2] += state[a, 2]
    if state[a, 1] == state[b, 1]:
        state[b, 1] += 1
    return b


@numba.njit(cache=True, nogil=True)  # releases the GIL: frames are segmented on a worker thread
def _felzenszwalb(
    n: int, ea: np.ndarray, eb: np.ndarray, w: np.ndarray, k: float, min_size: int
) -> np.ndarray:
    """Union-find over edges already sorted by weight; returns the root of every node.

    State is one int32 row (parent, rank, size) per pixel so that a root's fields share a cache line."""
    state = np.empty((n, 3), dtype=np.int32)
    for i in range(n):
        state[i, 0] = i
        state[i, 1] = 0
        state[i, 2] = 1
    thr = np.full(n, k, dtype=np.float64)
    for e in range(ea.shape[0]):
        a = _find(state, ea[e])
        b = _find(state, eb[e])
        if a != b and w[e] <= thr[a] and w[e] <= thr[b]:
            r = _join(state, a, b)
            thr[r] = w[e] + k / state[r, 2]
    for e in range(ea.shape[0]):  # merge components below min_size along the cheapest edges
        a = _find(state, ea[e])
        b = _find(state, eb[e])
        if a != b and (state[a, 2] < min_size or state[b, 2] < min_size):
            _join(state, a, b)
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = _find(state, i)
    return out


def depth_normals(depth: np.ndarray, K: np.ndarray, max_jump: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (H, W, 3) from depth by central differences of back-projected points, and a validity mask.

    A normal is invalid where a 4-neighbour has no depth or differs by more than `max_jump`·d (the
    difference would straddle a depth step and give a meaningless normal). At the image border the
    difference is one-sided (the edge pixel stands in for the missing neighbour). Computed in float64 by one
    compiled pass (tests/test_segments2d.py checks it against the array formulation).
    """
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    H, W = depth.shape
    K = np.asarray(K, dtype=np.float64)
    u = (np.arange(W, dtype=np.float32) - K[0, 2]) / K[0, 0]  # float64, as are the points
    v = (np.arange(H, dtype=np.float32) - K[1, 2]) / K[1, 1]
    return _depth_normals(depth, u, v, np.float32(max_jump))


@numba.njit(cache=True, nogil=True)  # releases the GIL: frames are segmented on a worker thread
def _depth_normals(
    depth: np.ndarray, u: np.ndarray, v: np.ndarray, max_jump: np.float32
) -> tuple[np.ndarray, np.ndarray]:
    H, W = depth.shape
    n = np.zeros((H, W, 3), dtype=np.float32)
    ok = np.zeros((H, W), dtype=np.bool_)
    for y in range(H):
        y0, y1 = max(y - 1, 0), min(y + 1, H - 1)
        for x in range(W):
            d = depth[y, x]
            if not d > 0:
                continue
            x0, x1 = max(x - 1, 0), min(x + 1, W - 1)
            valid = True
            for nb in (depth[y, x1], depth[y, x0], depth[y1, x], depth[y0, x]):
                if not (nb > 0 and abs(nb - d) <= max_jump * d):
                    valid = False
            if not valid:
                continue
            dr, dl, dd, du_ = depth[y, x1], depth[y, x0], depth[y1, x], depth[y0, x]
            ax = u[x1] * np.float64(dr) - u[x0] * np.float64(dl)  # P(y, x+1) − P(y, x−1)
            ay = v[y] * np.float64(dr) - v[y] * np.float64(dl)
            az = np.float64(dr) - np.float64(dl)
            bx = u[x] * np.float64(dd) - u[x] * np.float64(du_)  # P(y+1, x) − P(y−1, x)
            by = v[y1] * np.float64(dd) - v[y0] * np.float64(du_)
            bz = np.float64(dd) - np.float64(du_)
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            norm = np.sqrt(cx * cx + cy * cy + cz * cz)
            if norm > 0:
                n[y, x, 0] = cx / norm
                n[y, x, 1] = cy / norm
                n[y, x, 2] = cz / norm
                ok[y, x] = True
    return n, ok


@numba.njit(cache=True, nogil=True)  # releases the GIL: frames are segmented on a worker thread
def _edge_weights(
    lab: np.ndarray,
    d: np.ndarray,
    n: np.ndarray,
    ok: np.ndarray,
    ea: np.ndarray,
    eb: np.ndarray,
    use_geometry: bool,
    depth_weight: float,
    depth_jump: float,
    normal_weight: float,
) -> np.ndarray:
    """|ΔLab| + depth_weight·max(0, |Δd|/min(d) − depth_jump) + normal_weight·(1 − n_a·n_b) per edge."""
    w = np.empty(ea.shape[0], dtype=np.float32)
    for e in range(ea.shape[0]):
        a, b = ea[e], eb[e]
        dl, da, db = lab[a, 0] - lab[b, 0], lab[a, 1] - lab[b, 1], lab[a, 2] - lab[b, 2]
        x = np.sqrt(dl * dl + da * da + db * db)
        if use_geometry:
            if d[a] > 0 and d[b] > 0:
                x += depth_weight * max(0.0, abs(d[a] - d[b]) / min(d[a], d[b]) - depth_jump)
            if ok[a] and ok[b]:
                x += normal_weight * (1.0 - (n[a, 0] * n[b, 0] + n[a, 1] * n[b, 1] + n[a, 2] * n[b, 2]))
        w[e] = x
    return w


@functools.lru_cache(maxsize=4)
def _grid_edges(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """8-connected grid edges (each once) as flat pixel index pairs (cached per image size, read-only)."""
    idx = np.arange(H * W, dtype=np.int64).reshape(H, W)
    pairs = [
        (idx[:, :-1], idx[:, 1:]),  # right
        (idx[:-1, :], idx[1:, :]),  # down
        (idx[:-1, :-1], idx[1:, 1:]),  # down-right
        (idx[:-1, 1:], idx[1:, :-1]),  # down-left
    ]
    ea = np.concatenate([a.ravel() for a, _ in pairs]).astype(np.int32)
    eb = np.concatenate([b.ravel() for _, b in pairs]).astype(np.int32)
    ea.flags.writeable = eb.flags.writeable = False
    return ea, eb


@dataclass
class GraphSegmenter:
    """Felzenszwalb–Huttenlocher over pixels with colour + geometry edge weights.

    weight = |ΔLab| + depth_weight·max(0, |Δd|/min(d) − depth_jump) + normal_weight·(1 − n_a·n_b)
    (geometry terms only where both pixels have valid depth). Threshold τ = k / |component|.
    `k` and `min_size` are given for 640×480 and scale with the image area (`scale_with_area`), so a
    smaller image is cut into about as many regions; `min_area` (75 px, §5.1) stays absolute.
    """

    # tuned on the synthetic rooms (3 rooms × 3 frames at 640×480): region purity w.r.t. the GT parts
    # 0.92 (pixel-weighted 0.97) at ~56 regions per frame
    k: float = 500.0
    min_size: int = 400
    sigma: float = 1.5
    depth_weight: float = 1500.0
    depth_jump: float = 0.02
    normal_weight: float = 120.0
    normal_max_jump: float = 0.05
    min_area: int = MIN_REGION
    scale_with_area: bool = True
    name: str = "default"

    @property
    def uses_depth(self) -> bool:
        """Whether depth changes the regions (the caller then prepares it: segment_depth.py)."""
        return self.depth_weight > 0 or self.normal_weight > 0

    def edge_weights(
        self,
        color: np.ndarray,
        depth: np.ndarray | None,
        K: np.ndarray | None,
        ea: np.ndarray,
        eb: np.ndarray,
    ) -> np.ndarray:
        """(E,) float32 weight of every grid edge (ea[e], eb[e])."""
        img = color.astype(np.float32) / 255.0
        if self.sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.sigma)
        lab = cv2.cvtColor(img, cv2.COLOR_RGB2Lab).reshape(-1, 3)
        use_geometry = (
            depth is not None and K is not None and (self.depth_weight > 0 or self.normal_weight > 0)
        )
        if use_geometry:
            normals, ok = depth_normals(depth, K, self.normal_max_jump)
            d = depth.reshape(-1)
        else:
            normals, ok, d = np.zeros((1, 3), np.float32), np.zeros(1, bool), np.zeros(1, np.float32)
        return _edge_weights(
            lab,
            d,
            normals.reshape(-1, 3),
            ok.reshape(-1),
            ea,
            eb,
            use_geometry,
            float(self.depth_weight),
            float(self.depth_jump),
            float(self.normal_weight),
        )

    def __call__(
        self, color: np.ndarray, depth: np.ndarray | None = None, K: np.ndarray | None = None
    ) -> np.ndarray:
        if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise InputError(
                f"2D segmentation needs an (H, W, 3) uint8 image, got {color.shape} {color.dtype}"
            )
        H, W = color.shape[:2]
        if depth is not None and depth.shape != (H, W):
            raise InputError(f"depth {depth.shape} does not match the colour image {(H, W)}")
        ea, eb = _grid_edges(H, W)
        w = self.edge_weights(color, depth, K, ea, eb)
        scale = H * W / (640 * 480) if self.scale_with_area else 1.0
        k, min_size = float(self.k) * scale, max(1, round(self.min_size * scale))
        # edges by weight, ties in edge order (a stable sort), endpoints carried along by the radix sort
        roots = _felzenszwalb(H * W, *sort_edges_by_weight(w, ea, eb), k, min_size)
        return finalize_labels(roots.reshape(H, W) + 1, self.min_area)


# --------------------------------------------------------------------------- SAM (optional)

# §5.1 automatic-generator settings
SAM_SETTINGS = {
    "points_per_side": 32,
    "pred_iou_thresh": 0.88,
    "stability_score_thresh": 0.92,
    "box_nms_thresh": 0.7,
    "min_mask_region_area": 10,
}

_SAM2_CONFIGS = {"tiny": "t", "small": "s", "base_plus": "b+", "large": "l"}


@dataclass
class SamSegmenter:
    """segment-anything / sam2 automatic masks → one label map (largest-first painting, ≥ 75 px).

    Deviation: the release runs Semantic-SAM on an image resized to a 640 px short side and counts the
    75 px there; here masks come at the frame's own resolution and are counted there.
    """

    generator: object
    min_area: int = MIN_REGION
    name: str = "sam"
    uses_depth: bool = False  # colour only

    def __call__(
        self, color: np.ndarray, depth: np.ndarray | None = None, K: np.ndarray | None = None
    ) -> np.ndarray:
        masks = [m["segmentation"] for m in self.generator.generate(color)]
        return paint_masks(masks, color.shape[:2], self.min_area)


def _device() -> str:
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _sam_generator(ckpt: Path) -> object:
    """Build the automatic mask generator; imports are local so the package stays optional."""
    stem = ckpt.name.lower()
    if stem.startswith("sam2"):
        try:
            from sam2.automatic_mask_generator import SAM2AutomaticMaskGenerator
            from sam2.build_sam import build_sam2
        except ImportError as err:
            raise InputError(f"sam:{ckpt} needs the sam2 package (pip install sam2)") from err
        size = next((v for k, v in _SAM2_CONFIGS.items() if k in stem), None)
        if size is None:
            raise InputError(
                f"cannot tell the sam2 model size from {ckpt.name} (expected tiny/small/base_plus/large)"
            )
        version = "sam2.1" if stem.startswith("sam2.1") else "sam2"
        config = f"configs/{version}/{version}_hiera_{size}.yaml"
        model = _load(lambda: build_sam2(config, str(ckpt), device=_device()), ckpt)
        return SAM2AutomaticMaskGenerator(model, **SAM_SETTINGS)
    try:
        from segment_anything import SamAutomaticMaskGenerator, sam_model_registry
    except ImportError as err:
        raise InputError(
            f"sam:{ckpt} needs the segment-anything package (pip install segment-anything)"
        ) from err
    kind = next((k for k in ("vit_h", "vit_l", "vit_b") if k in stem), "vit_h")
    model = _load(lambda: sam_model_registry[kind](checkpoint=str(ckpt)).to(_device()), ckpt)
    return SamAutomaticMaskGenerator(model, **SAM_SETTINGS)


def _load(build, ckpt: Path):
    """Run a model constructor; any failure becomes one InputError line naming the checkpoint."""
    try:
        return build()
    except Exception as err:  # third-party loaders raise anything
        raise InputError(f"could not load SAM checkpoint {ckpt}: {type(err).__name__}: {err}") from err


def check_segmenter_spec(spec: str) -> Path | None:
    """Validate a segmenter spec without building it (fail fast); the SAM checkpoint path, if any."""
    if spec == "default":
        return None
    if spec.startswith("sam:"):
        if not spec[4:]:
            raise InputError("sam needs a checkpoint path: --segments2d sam:PATH/TO/sam_vit_h_4b8939.pth")
        ckpt = Path(spec[4:]).expanduser()
        if not ckpt.is_file():
            raise InputError(f"SAM checkpoint not found: {ckpt}; download it or use --segments2d default")
        return ckpt
    raise InputError(f"unknown 2D segmenter {spec!r}: use 'default' or 'sam:CKPT_PATH'")


def get_segmenter(spec: str = "default") -> Segmenter:
    """'default' (graph segmentation, no weights) or 'sam:CKPT_PATH'."""
    ckpt = check_segmenter_spec(spec)
    if ckpt is None:
        return GraphSegmenter()
    return SamSegmenter(_sam_generator(ckpt), name=f"sam:{ckpt.name}")
