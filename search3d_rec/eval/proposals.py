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


def gt_instances(object_gt: np.ndarray) -> np.ndarray:
    """Per-vertex instance index 0..G-1 from an object GT encoding (0 = no object → -1)."""
    ids = np.asarray(object_gt)
    values, inverse = np.unique(ids, return_inverse=True)
    instance = inverse.reshape(-1) - (1 if values.size and values[0] == 0 else 0)
    return np.where(ids > 0, instance, -1)


def proposal_counts(
    gt_instance: np.ndarray, masks: list[np.ndarray], threshold: float = 0.5
) -> dict[str, int]:
    """GT objects and proposals, and how many of each are matched at IoU ≥ threshold (pooled over rooms)."""
    present = np.unique(gt_instance[gt_instance >= 0])
    if not masks or present.size == 0:
        return {"gt": int(present.size), "matched_gt": 0, "proposals": len(masks), "matched_proposals": 0}
    props = ObjectProposals(
        [np.flatnonzero(m) if m.dtype == bool else np.asarray(m) for m in masks], None, ""
    )
    iou = iou_matrix(gt_instance, props.labels(gt_instance.shape[0]))[present]
    return {
        "gt": int(present.size),
        "matched_gt": int(np.count_nonzero(iou.max(axis=1) >= threshold)),
        "proposals": len(masks),
        "matched_proposals": int(np.count_nonzero(iou.max(axis=0) >= threshold)),
    }


def proposal_summary(counts: list[dict[str, int]]) -> dict[str, float]:
    """Pooled class-agnostic recall and precision at IoU 0.5 (`recall50`, `precision50`) of per-room counts."""
    total = {k: sum(c[k] for c in counts) for k in ("gt", "matched_gt", "proposals", "matched_proposals")}
    return {
        "recall50": total["matched_gt"] / total["gt"] if total["gt"] else float("nan"),
        "precision50": total["matched_proposals"] / total["proposals"] if total["proposals"] else 0.0,
        **total,
    }
