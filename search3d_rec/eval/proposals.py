"""Class-agnostic proposal quality: IoU between GT instances and proposals, recall and precision."""

from __future__ import annotations

import numpy as np

from search3d_rec.objects.proposals import ObjectProposals


def iou_matrix(gt_ids: np.ndarray, pred_ids: np.ndarray) -> np.ndarray:
    """(G, P) IoU between per-vertex GT instance ids and predicted ids (−1 = none in both)."""
    g = gt_ids.max() + 1
    p = pred_ids.max() + 1
    both = (gt_ids >= 0) & (pred_ids >= 0)
    inter = np.zeros((g, p))
    np.add.at(inter, (gt_ids[both], pred_ids[both]), 1)
    gs = np.bincount(gt_ids[gt_ids >= 0], minlength=g)[:, None]
    ps = np.bincount(pred_ids[pred_ids >= 0], minlength=p)[None, :]
    return inter / np.maximum(gs + ps - inter, 1)


def object_scores(
    gt_instance: np.ndarray, props: ObjectProposals, threshold: float = 0.5
) -> tuple[float, float]:
    """(recall, precision) of proposals against GT objects at IoU ≥ threshold."""
    if len(props) == 0:
        return 0.0, 0.0
    iou = iou_matrix(gt_instance, props.labels(gt_instance.shape[0]))
    present = np.bincount(gt_instance[gt_instance >= 0]) > 0
    recall = float((iou.max(axis=1) >= threshold)[present].mean())
    precision = float((iou.max(axis=0) >= threshold).mean())
    return recall, precision
