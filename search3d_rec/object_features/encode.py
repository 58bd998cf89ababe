"""Object features (paper step 4, §3.3–3.4): the mean of the unit embeddings of multi-level crops around the
object's visible pixels in its top-K views.

The release saves the object mean *without* normalising it (§3.4, §12 #9); we normalise so every feature
is ready for cosine (zero rows for objects no view saw)."""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Callable, Sequence

import numpy as np

from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError
from search3d_rec.object_features.crops import crop_boxes, cut
from search3d_rec.object_features.views import ObjectViews, read_posed_frames
from search3d_rec.scan import Scan

log = logging.getLogger("search3d_rec")


OnCrops = Callable[[int, list[np.ndarray], np.ndarray], None]


def batch_of(encoder, batch_size: int | None = None) -> int:
    """The batch size to use: the one asked for, else the encoder's own (32 for encoders without one)."""
    return int(batch_size or getattr(encoder, "batch_size", 32))


def encode_crops(
    encoder, crops: Sequence[np.ndarray], batch_size: int | None = None, keys: Sequence | None = None
) -> np.ndarray:
    """Unit image embeddings (n, D) float32 of the crops, encoded in batches (default: the encoder's own
    batch size). Crops with equal `keys` (e.g. (frame, box)) are the same pixels and are encoded once."""
    if keys is not None:
        unique: dict = {}
        first, inverse = [], np.empty(len(crops), dtype=np.int64)
        for i, key in enumerate(keys):
            if key not in unique:
                unique[key] = len(first)
                first.append(i)
            inverse[i] = unique[key]
        if len(first) < len(crops):
            return encode_crops(encoder, [crops[i] for i in first], batch_size)[inverse]
    batch_size = batch_of(encoder, batch_size)
    out = np.zeros((len(crops), int(encoder.dim)), dtype=np.float32)
    for s in range(0, len(crops), batch_size):
        emb = np.asarray(encoder.encode_images(list(crops[s : s + batch_size])), dtype=np.float32)
        if emb.shape != (min(batch_size, len(crops) - s), int(encoder.dim)):
            raise InputError(
                f"encoder {encoder.name} returned {emb.shape} for {len(crops[s : s + batch_size])} crops"
            )
        out[s : s + batch_size] = emb
    return normalize_rows(out)


def object_features(
    scan: Scan,
    views: ObjectViews,
    encoder,
    levels: int = 3,
    ratio: float = 0.1,
    on_crops: OnCrops | None = None,
    batch_size: int | None = None,
) -> np.ndarray:
    """(M, D) float32: L2-normalised mean of the unit crop embeddings over each object's top views.

    Only the top views' frames are read, each once. Crops of many objects and frames share encoder batches
    (default size: the encoder's); a crop level clipped to the same box as another is encoded once.
    `on_crops(object_id, crops, boxes)` gets, once per seen object, its crops and rows
    (frame_index, level, x1, y1, x2, y2).
    """
    M, D = views.num_objects, int(encoder.dim)
    jobs: dict[int, list[tuple[int, int]]] = defaultdict(list)  # position -> [(object, view slot)]
    for o in range(M):
        for j, pos in enumerate(views.top_views[o]):
            jobs[int(pos)].append((o, j))
    remaining = np.array([len(views.top_views[o]) for o in range(M)])
    sums = np.zeros((M, D), dtype=np.float64)
    pending_crops: list[np.ndarray] = []
    pending_obj: list[int] = []
    pending_keys: list[tuple[int, ...]] = []
    batch_size = batch_of(encoder, batch_size)
    kept_crops: dict[int, list[np.ndarray]] = defaultdict(list)  # only for on_crops
    kept_rows: dict[int, list[tuple[int, ...]]] = defaultdict(list)

    def flush() -> None:
        if pending_crops:
            emb = encode_crops(encoder, pending_crops, batch_size, keys=pending_keys)
            np.add.at(sums, np.asarray(pending_obj), emb)
            pending_crops.clear()
            pending_obj.clear()
            pending_keys.clear()

    for pos, frame in read_posed_frames(scan, np.array(sorted(jobs), dtype=np.int64)):
        H, W = frame.color.shape[:2]
        for o, j in jobs[pos]:
            x1, y1, x2, y2 = (int(b) for b in views.top_boxes[o][j])
            for level, box in enumerate(crop_boxes(x1, y1, x2, y2, W, H, levels, ratio)):
                crop = cut(frame.color, box)
                pending_crops.append(crop)
                pending_obj.append(o)
                pending_keys.append((pos, *(int(b) for b in box)))
                if on_crops is not None:
                    kept_crops[o].append(crop)
                    kept_rows[o].append((frame.index, level, *(int(b) for b in box)))
            remaining[o] -= 1
            if on_crops is not None and remaining[o] == 0:
                on_crops(o, kept_crops.pop(o), np.asarray(kept_rows.pop(o), dtype=np.int64))
        if len(pending_crops) >= batch_size:
            flush()
    flush()
    if on_crops is not None:  # objects whose last view could not be read
        for o in sorted(kept_crops):
            on_crops(o, kept_crops[o], np.asarray(kept_rows[o], dtype=np.int64))
    # mean of unit vectors, then normalised (the release stops at the mean); zero rows stay zero
    return normalize_rows(sums)
