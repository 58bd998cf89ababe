"""Object masks from a file (Mask3D / OpenMask3D convention) or from the scan's ground truth."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.objects.proposals import ObjectProposals
from search3d_rec.scan import GroundTruth

log = logging.getLogger("search3d_rec")


def gt_objects(gt: GroundTruth, num_vertices: int, min_vertices: int = 1) -> ObjectProposals:
    """One mask per ground-truth object instance (ascending id); structure (−1) belongs to none."""
    inst = np.asarray(gt.object_instance)
    if inst.shape[0] != num_vertices:
        raise InputError(
            f"ground truth has {inst.shape[0]} vertices but the mesh has {num_vertices}; use the matching mesh"
        )
    masks = [np.flatnonzero(inst == i) for i in np.unique(inst[inst >= 0])]
    return ObjectProposals([m for m in masks if m.size >= min_vertices], None, "gt")


def _read_mask_arrays(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(masks, scores or None) from a .pt/.pth, .npy or .npz file."""
    suffix = path.suffix.lower()
    if suffix not in (".pt", ".pth", ".npy", ".npz"):
        raise InputError(f"mask file {path} has an unknown type; give a .pt, .npy or .npz file")
    try:
        obj = _load_arrays(path, suffix)
    except InputError:
        raise
    except Exception as err:  # noqa: BLE001 - any reader failure means the file is not a mask array
        raise InputError(
            f"mask file {path} is not a readable {suffix} array file ({_why_unreadable(err)}); "
            "save the masks with numpy.save / torch.save of a plain tensor"
        ) from None

    def as_np(x) -> np.ndarray:
        return x.numpy() if hasattr(x, "numpy") else np.asarray(x)

    scores = None
    if isinstance(obj, dict):
        arrays = {k: v for k, v in obj.items() if hasattr(v, "shape")}
        mask_key = next((k for k in ("masks", "pred_masks", "mask") if k in arrays), None)
        if mask_key is None and len(arrays) == 1:
            mask_key = next(iter(arrays))
        if mask_key is None:
            raise InputError(f"mask file {path} holds {sorted(arrays)}; store the (N, M) array as 'masks'")
        score_key = next((k for k in ("scores", "pred_scores", "confidences") if k in arrays), None)
        masks = as_np(arrays[mask_key])
        scores = as_np(arrays[score_key]) if score_key else None
    elif isinstance(obj, (tuple, list)) and len(obj) == 2:
        masks, scores = as_np(obj[0]), as_np(obj[1])
    else:
        masks = as_np(obj)
    return masks, scores


def _load_arrays(path: Path, suffix: str):
    """The raw object stored in a mask file; pickled Python objects are refused, never executed."""
    import warnings

    if suffix in (".pt", ".pth"):
        import torch

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
        if arr.dtype.kind not in "biuf":
            raise InputError(f"mask file {path} holds {arr.dtype} values; expected booleans or numbers")
        return arr
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _why_unreadable(err: Exception) -> str:
    text = str(err)
    if "pickle" in text.lower() or "weights_only" in text or "object arrays" in text.lower():
        return "it holds pickled Python objects, which are not loaded for safety"
    first = text.splitlines()[0] if text else type(err).__name__
    return first[:120]


def check_mask_file(path: str | Path) -> None:
    """Fail fast (before any data is loaded) on a mask file that is missing or holds no mask array."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mask file {path} does not exist; pass masks:PATH with a .pt/.npy/.npz file")
    masks, _ = _read_mask_arrays(path)
    _check_shape(path, masks)


def _check_shape(path: Path, masks: np.ndarray) -> None:
    if masks.dtype.kind not in "biuf":
        raise InputError(f"mask file {path} holds {masks.dtype} values; expected (N_vertices, M) booleans")
    if masks.ndim == 1 and masks.dtype.kind == "f":
        raise InputError(
            f"mask file {path} holds a 1-D float array; expected (N_vertices, M) booleans "
            "or N_vertices integer instance ids"
        )
    if masks.ndim not in (1, 2):
        raise InputError(f"mask file {path} holds a {masks.ndim}-D array; expected (N_vertices, M) booleans")


def load_mask_file(path: str | Path, num_vertices: int, min_vertices: int = 1) -> ObjectProposals:
    """Precomputed (N_vertices, M) masks; overlaps resolved by `resolve_overlaps`.

    A (M, N_vertices) array is accepted too (transposed) when only that reading matches the mesh.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mask file {path} does not exist; pass masks:PATH with a .pt/.npy/.npz file")
    masks, scores = _read_mask_arrays(path)
    _check_shape(path, masks)
    if masks.ndim == 1:
        if masks.shape[0] != num_vertices:
            raise InputError(
                f"mask file {path} holds a 1-D array of {masks.shape[0]} values but the mesh has {num_vertices} "
                "vertices; give (N_vertices, M) booleans or one instance id per mesh vertex"
            )
        if masks.dtype.kind == "b":
            masks = masks[:, None]
        else:  # one instance id per vertex (negative: no object)
            ids = np.unique(masks[masks >= 0])
            masks = masks[:, None] == ids[None, :]
            scores = None
    if masks.shape[0] != num_vertices and masks.shape[1] == num_vertices:
        masks = masks.T
    if masks.shape[0] != num_vertices:
        raise InputError(
            f"mask file {path} has masks over {masks.shape[0]} vertices but the mesh has {num_vertices}; "
            "use the mesh the masks were predicted on"
        )
    masks = masks.astype(bool)
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float32).reshape(-1)
        if scores.shape[0] != masks.shape[1]:
            log.warning("ignoring %d scores for %d masks in %s", scores.shape[0], masks.shape[1], path)
            scores = None
    kept, kept_scores = resolve_overlaps(masks, scores, min_vertices)
    return ObjectProposals(kept, kept_scores, f"masks:{path}")


def resolve_overlaps(
    masks: np.ndarray, scores: np.ndarray | None = None, min_vertices: int = 1
) -> tuple[list[np.ndarray], np.ndarray | None]:
    """Make (N, M) boolean masks disjoint; return index masks (file order) and their scores.

    Tie rule: a vertex claimed by several masks goes to the mask with the higher score; with equal or no
    scores, to the smaller mask (the more specific object, as when masks are painted large-to-small), and
    then to the earlier mask. Masks left with fewer than `min_vertices` vertices are dropped.
    """
    n, m = masks.shape
    sizes = masks.sum(axis=0)
    s = np.zeros(m) if scores is None else np.asarray(scores, dtype=np.float64)
    priority = np.lexsort((np.arange(m), sizes, -s))  # best first
    owner = np.full(n, -1, dtype=np.int64)
    for j in priority[::-1]:  # worst first, so the best mask paints last and wins
        owner[masks[:, j]] = j
    kept = [j for j in range(m) if np.count_nonzero(owner == j) >= max(1, min_vertices)]
    out = [np.flatnonzero(owner == j) for j in kept]
    return out, (None if scores is None else np.asarray(scores, dtype=np.float32)[kept])
