"""Evaluation: ScanNet-benchmark instance AP, semantic mIoU / mean accuracy, open-vocabulary labelling.

`evaluate_instances` reproduces `evaluate_semantic_instance.py` of the ScanNet benchmark: ground truth
is one integer per vertex, `label_id * 1000 + instance` (0 = unannotated; ids < 1000 are groups and are
ignored); predictions are vertex masks with a class id and a confidence. IoU thresholds 0.50:0.05:0.90
averaged as AP, plus AP50 and AP25; a match needs IoU strictly greater than the threshold; per GT,
predictions are tried greedily in the order given (the benchmark's order — pass them sorted by score, or
use `match_order="score"`); a prediction that matches nothing is not a false positive when more than the
threshold of its vertices lie on void, group or too-small ground truth; AP integrates the precision over
recall steps as the benchmark does. A class with GT but no prediction scores 0; a class without GT, NaN.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError

AP_OVERLAPS = np.arange(0.5, 0.95, 0.05)  # 0.50 … 0.90 (9 values)
ALL_OVERLAPS = np.append(AP_OVERLAPS, 0.25)


@dataclass
class Prediction:
    """One predicted instance: a boolean vertex mask (or vertex indices), class id and confidence."""

    mask: np.ndarray
    label_id: int
    confidence: float = 1.0


@dataclass
class APResult:
    ap: float
    ap50: float
    ap25: float
    per_class: dict[str, dict[str, float]] = field(default_factory=dict)  # label -> {ap, ap50, ap25}
    matrix: np.ndarray | None = None  # (classes, len(ALL_OVERLAPS))

    def group(self, labels: Sequence[str]) -> dict[str, float]:
        """nanmean of the per-class values over a subset (e.g. ScanNet200 head/common/tail)."""
        rows = [self.per_class[name] for name in labels if name in self.per_class]
        return {k: nanmean([r[k] for r in rows]) for k in ("ap", "ap50", "ap25")}


def nanmean(values) -> float:
    """Mean of the non-NaN values; NaN when there is none (no warning)."""
    values = np.asarray(list(values), dtype=np.float64)
    if values.size == 0 or np.all(np.isnan(values)):
        return float("nan")
    return float(np.nanmean(values))


@dataclass
class _GT:
    instance_id: int
    vert_count: int
    matched: list = field(default_factory=list)  # [(pred key, intersection)]


@dataclass
class _Pred:
    key: int
    vert_count: int
    confidence: float
    void_intersection: int
    matched: list = field(default_factory=list)  # [(_GT, intersection)]


def _as_bool_mask(mask: np.ndarray, n: int) -> np.ndarray:
    """A prediction's (n,) boolean vertex mask from a boolean mask, a 0/1 integer mask of length n, or an
    array of vertex indices. An integer array of length n holding only 0 and 1 is read as a mask; an
    integer array of length n with other values is ambiguous (indices or labels?) and refused."""
    mask = np.asarray(mask)
    if mask.dtype == bool:
        if mask.shape != (n,):
            raise InputError(f"prediction mask has {mask.shape[0]} entries, ground truth {n}")
        return mask
    if not np.issubdtype(mask.dtype, np.integer):
        raise InputError(f"prediction mask must be boolean, 0/1 or vertex indices (integers), got {mask.dtype}")
    if mask.shape == (n,) and n > 0:
        values = np.unique(mask)
        if np.isin(values, (0, 1)).all():
            return mask.astype(bool)
        raise InputError(f"prediction mask has {n} integer entries (one per vertex) but values other than 0/1; "
                         "pass a boolean mask, a 0/1 mask or an array of vertex indices of another length")
    mask = mask.reshape(-1).astype(np.int64)
    if mask.size and (mask.min() < 0 or mask.max() >= n):
        raise InputError(f"prediction vertex indices must lie in [0, {n - 1}]")
    out = np.zeros(n, dtype=bool)
    out[mask] = True
    return out


def _assign(gt_ids: np.ndarray, preds: Sequence[Prediction], class_ids: Sequence[int], min_region_size: int,
            key_offset: int, match_order: str):
    """Per class: GT instances with their overlapping predictions, and predictions with their GT."""
    valid = set(int(c) for c in class_ids)
    gts: dict[int, list[_GT]] = {c: [] for c in valid}
    for inst in np.unique(gt_ids):
        if inst == 0 or int(inst) // 1000 not in valid:
            continue
        gts[int(inst) // 1000].append(_GT(int(inst), int(np.count_nonzero(gt_ids == inst))))
    void = ~np.isin(gt_ids // 1000, list(valid))
    order = list(range(len(preds)))
    if match_order == "score":
        order.sort(key=lambda i: -float(preds[i].confidence))  # stable: input order among ties
    pred_lists: dict[int, list[_Pred]] = {c: [] for c in valid}
    for i in order:
        p = preds[i]
        if int(p.label_id) not in valid:
            continue
        mask = _as_bool_mask(p.mask, gt_ids.shape[0])
        count = int(np.count_nonzero(mask))
        if count < min_region_size:
            continue
        pred = _Pred(key_offset + i, count, float(p.confidence), int(np.count_nonzero(void & mask)))
        for gt in gts[int(p.label_id)]:
            inter = int(np.count_nonzero((gt_ids == gt.instance_id) & mask))
            if inter > 0:
                pred.matched.append((gt, inter))
                gt.matched.append((pred, inter))
        pred_lists[int(p.label_id)].append(pred)
    return gts, pred_lists


def _average_precision(y_true: np.ndarray, y_score: np.ndarray, hard_false_negatives: int) -> float:
    """The benchmark's precision–recall integration over unique score thresholds."""
    order = np.argsort(y_score, kind="stable")
    y_score_sorted = y_score[order]
    y_true_cumsum = np.cumsum(y_true[order])
    _, unique_indices = np.unique(y_score_sorted, return_index=True)
    num_points = len(unique_indices) + 1
    num_examples = len(y_score_sorted)
    num_true = y_true_cumsum[-1] if len(y_true_cumsum) else 0
    precision = np.zeros(num_points)
    recall = np.zeros(num_points)
    cumsum_with_zero = np.append(y_true_cumsum, 0)  # index -1 reads the 0
    for j, idx in enumerate(unique_indices):
        cumsum = cumsum_with_zero[idx - 1]
        tp = num_true - cumsum
        fp = num_examples - idx - tp
        fn = cumsum + hard_false_negatives
        precision[j] = tp / (tp + fp) if tp + fp > 0 else 0.0
        recall[j] = tp / (tp + fn) if tp + fn > 0 else 0.0
    precision[-1], recall[-1] = 1.0, 0.0
    padded = np.concatenate([[recall[0]], recall, [0.0]])
    step_widths = np.convolve(padded, [-0.5, 0, 0.5], "valid")
    return float(np.dot(precision, step_widths))


def evaluate_instances(
    scenes: Sequence[tuple[np.ndarray, Sequence[Prediction]]],
    class_ids: Sequence[int],
    class_labels: Sequence[str] | None = None,
    *,
    min_region_size: int = 100,
    match_order: str = "input",
) -> APResult:
    """ScanNet-style AP over scenes of (per-vertex GT ids, predictions). See the module docstring."""
    class_ids = [int(c) for c in class_ids]
    labels = list(class_labels) if class_labels is not None else [str(c) for c in class_ids]
    assigned = []
    offset = 0
    for gt_ids, preds in scenes:
        gt_ids = np.asarray(gt_ids, dtype=np.int64)
        assigned.append(_assign(gt_ids, preds, class_ids, min_region_size, offset, match_order))
        offset += len(preds)

    ap = np.zeros((len(class_ids), len(ALL_OVERLAPS)))
    for oi, threshold in enumerate(ALL_OVERLAPS):
        visited: set[int] = set()
        for ci, class_id in enumerate(class_ids):
            y_true: list[float] = []
            y_score: list[float] = []
            hard_fn = 0
            has_gt = has_pred = False
            for gts, pred_lists in assigned:
                gt_list = [g for g in gts[class_id] if g.instance_id >= 1000 and g.vert_count >= min_region_size]
                preds = pred_lists[class_id]
                has_gt |= bool(gt_list)
                has_pred |= bool(preds)
                cur_true = [1.0] * len(gt_list)
                cur_score = [-np.inf] * len(gt_list)
                cur_match = [False] * len(gt_list)
                for gi, gt in enumerate(gt_list):
                    found = False
                    for pred, inter in gt.matched:
                        if pred.key in visited:
                            continue
                        iou = inter / (gt.vert_count + pred.vert_count - inter)
                        if iou > threshold:
                            if cur_match[gi]:
                                # A second prediction on a matched GT: the lower score is a false positive.
                                low = min(cur_score[gi], pred.confidence)
                                cur_score[gi] = max(cur_score[gi], pred.confidence)
                                cur_true.append(0.0)
                                cur_score.append(low)
                                cur_match.append(True)
                            else:
                                found = True
                                cur_match[gi] = True
                                cur_score[gi] = pred.confidence
                                visited.add(pred.key)
                    if not found:
                        hard_fn += 1
                y_true += [t for t, m in zip(cur_true, cur_match, strict=True) if m]
                y_score += [s for s, m in zip(cur_score, cur_match, strict=True) if m]
                for pred in preds:
                    if any(inter / (gt.vert_count + pred.vert_count - inter) > threshold for gt, inter in pred.matched):
                        continue
                    ignored = pred.void_intersection
                    for gt, inter in pred.matched:
                        if gt.instance_id < 1000:
                            ignored += inter
                        if gt.vert_count < min_region_size:
                            ignored += inter
                    if ignored / pred.vert_count <= threshold:
                        y_true.append(0.0)
                        y_score.append(pred.confidence)
            if has_gt and has_pred:
                ap[ci, oi] = _average_precision(np.asarray(y_true), np.asarray(y_score), hard_fn)
            elif has_gt:
                ap[ci, oi] = 0.0
            else:
                ap[ci, oi] = np.nan

    i50 = int(np.flatnonzero(np.isclose(ALL_OVERLAPS, 0.5))[0])
    i25 = int(np.flatnonzero(np.isclose(ALL_OVERLAPS, 0.25))[0])
    main = ~np.isclose(ALL_OVERLAPS, 0.25)
    per_class = {
        label: {"ap": nanmean(ap[ci, main]), "ap50": float(ap[ci, i50]), "ap25": float(ap[ci, i25])}
        for ci, label in enumerate(labels)
    }
    return APResult(
        ap=nanmean(ap[:, main]), ap50=nanmean(ap[:, i50]), ap25=nanmean(ap[:, i25]),
        per_class=per_class, matrix=ap,
    )


def semantic_scores(gt: np.ndarray, pred: np.ndarray, num_classes: int, ignore: int = -1) -> dict:
    """mIoU and mean class accuracy of per-vertex labels (classes absent from the GT are excluded)."""
    gt = np.asarray(gt, dtype=np.int64)
    pred = np.asarray(pred, dtype=np.int64)
    keep = gt != ignore
    gt, pred = gt[keep], pred[keep]
    pred = np.where((pred >= 0) & (pred < num_classes), pred, num_classes)  # unknown → never correct
    confusion = np.bincount(gt * (num_classes + 1) + pred, minlength=num_classes * (num_classes + 1))
    confusion = confusion.reshape(num_classes, num_classes + 1)  # last column: invalid predictions
    tp = np.diag(confusion[:, :num_classes]).astype(np.float64)
    gt_count = confusion.sum(axis=1).astype(np.float64)
    pred_count = confusion[:, :num_classes].sum(axis=0).astype(np.float64)
    present = gt_count > 0
    iou = np.where(present, tp / np.maximum(gt_count + pred_count - tp, 1), np.nan)
    acc = np.where(present, tp / np.maximum(gt_count, 1), np.nan)
    return {
        "miou": nanmean(iou),
        "macc": nanmean(acc),
        "per_class_iou": iou,
        "per_class_acc": acc,
    }


def assign_labels(mask_features: np.ndarray, text_features: np.ndarray, all_ones: bool = False):
    """Open-vocabulary protocol: each mask takes the argmax label; confidence = its cosine (or 1.0).

    OpenMask3D and Open3DIS give every mask confidence 1.0; both conventions are supported.
    """
    f = normalize_rows(mask_features)
    t = normalize_rows(text_features)
    sims = f @ t.T
    labels = np.argmax(sims, axis=1)
    conf = np.ones(len(labels)) if all_ones else sims[np.arange(len(labels)), labels]
    return labels, conf.astype(np.float64)
