"""Scoring of a hierarchy against class text embeddings: per-mask class scores, labelled predictions for the
AP evaluator, per-vertex labels, and the retrieval numbers (precision@k, best-match IoU)."""

from __future__ import annotations

import math

import numpy as np

from search3d_rec.eval.metrics import Prediction
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.retrieval import SearchIndex, normalize, top_indices

TOP = 10  # results looked at per retrieval query


def class_scores(h: Hierarchy, text: np.ndarray, level: str) -> np.ndarray:
    """(K, C) score of every object (level "object") or segment ("segment": its cosine alone; "avg" or
    "max": the hierarchical score) for every class text embedding."""
    index = SearchIndex.from_hierarchy(h)
    text = normalize(text)[0]
    if level == "object":
        return index.cosines(text, index.object_matrix, index.object_valid).T
    if level == "segment":
        return index.cosines(text, index.segment_matrix, index.segment_valid).T
    names = [f"class {i}" for i in range(len(text))]
    results = index.search(text, names, target="segment", mode=level, top=1)
    return np.stack([r.segment_scores for r in results], axis=1)


def labelled_predictions(
    masks: list[np.ndarray], scores: np.ndarray, class_ids: list[int], all_ones: bool = False
) -> list[Prediction]:
    """One prediction per mask: the argmax class, confidence = its score (or 1.0)."""
    best = np.argmax(scores, axis=1) if len(masks) else np.zeros(0, dtype=np.int64)
    ids = np.asarray(class_ids)
    return [
        Prediction(m, int(ids[b]), 1.0 if all_ones else float(scores[i, b]))
        for i, (m, b) in enumerate(zip(masks, best, strict=True))
    ]


def material_vertex_labels(h: Hierarchy, scores: np.ndarray) -> np.ndarray:
    """Per vertex the argmax material of its segment; -1 outside every segment."""
    seg_label = np.argmax(scores, axis=1)
    return np.where(h.segment_ids >= 0, seg_label[np.maximum(h.segment_ids, 0)], -1)


def _majority(labels: np.ndarray) -> int:
    labels = labels[labels >= 0]
    return int(np.bincount(labels).argmax()) if labels.size else -1


def segment_majority(h: Hierarchy, vertex_label: np.ndarray) -> np.ndarray:
    """(S,) int64: the most common non-negative vertex label of each segment (-1 when it has none)."""
    return np.array([_majority(vertex_label[m]) for m in h.segment_masks()], dtype=np.int64)


def precision_at_k(
    h: Hierarchy, scores: np.ndarray, vertex_label: np.ndarray, label: int, k: int = TOP
) -> dict:
    """Precision of the k best segments for `label`, a segment counting when its majority vertex label is
    `label`; k is capped at the number of such segments (none: precision NaN)."""
    majority = segment_majority(h, vertex_label)
    relevant = int(np.count_nonzero(majority == label))
    if relevant == 0:
        return {"precision": math.nan, "k": 0, "relevant": 0}
    kk = min(k, relevant)
    top = top_indices(scores, kk)
    return {"precision": float(np.mean(majority[top] == label)), "k": kk, "relevant": relevant}


def best_match_iou(
    h: Hierarchy, scores: np.ndarray, gt_ids: np.ndarray, class_id: int, k: int = TOP
) -> float:
    """Best IoU between any of the k best segments and any GT instance of `class_id` (NaN: none in GT)."""
    instances = np.unique(gt_ids[gt_ids // 1000 == class_id])
    if instances.size == 0:
        return math.nan
    best = 0.0
    for s in top_indices(scores, min(k, h.num_segments)).tolist():
        seg = h.segment_ids == s
        for g in instances:
            gt = gt_ids == g
            inter = np.count_nonzero(seg & gt)
            if inter:
                best = max(best, inter / np.count_nonzero(seg | gt))
    return float(best)
