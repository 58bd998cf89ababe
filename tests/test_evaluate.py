"""ScanNet-benchmark AP on hand-computed cases, semantic scores, open-vocabulary labelling."""

import math

import numpy as np
import pytest

from search3d_rec.eval.metrics import Prediction, assign_labels, evaluate_instances, semantic_scores


def _gt(*instances, n=1000):
    """Per-vertex ids: instances given as (label_id, instance, start, stop)."""
    ids = np.zeros(n, dtype=np.int64)
    for label, inst, a, b in instances:
        ids[a:b] = label * 1000 + inst
    return ids


def _ap50(result, label="1"):
    return result.per_class[label]["ap50"]


# Vertices 600..1000 belong to a class-2 object, so class-1 predictions there are real false positives
# (predictions on unannotated vertices would be ignored, as the benchmark does).
BACKGROUND = (2, 1, 600, 1000)


def _mask(a, b, n=1000):
    m = np.zeros(n, dtype=bool)
    m[a:b] = True
    return m


def test_perfect_prediction_is_ap_one():
    gt = _gt((1, 1, 0, 200))
    r = evaluate_instances([(gt, [Prediction(_mask(0, 200), 1, 0.3)])], [1])
    assert r.ap == pytest.approx(1.0) and r.ap50 == pytest.approx(1.0) and r.ap25 == pytest.approx(1.0)


def test_all_confidence_one_collapses_to_r_times_one_plus_p_over_two():
    gt = _gt((1, 1, 0, 200), (1, 2, 300, 500), BACKGROUND)
    preds = [Prediction(_mask(0, 200), 1), Prediction(_mask(600, 800), 1), Prediction(_mask(800, 1000), 1)]
    r = evaluate_instances([(gt, preds)], [1, 2])
    P, R = 1 / 3, 1 / 2
    assert _ap50(r) == pytest.approx(R * (1 + P) / 2)


def test_ranked_predictions_hand_computed():
    gt = _gt((1, 1, 0, 200), (1, 2, 300, 500), BACKGROUND)
    preds = [Prediction(_mask(0, 200), 1, 0.9), Prediction(_mask(600, 800), 1, 0.8),
             Prediction(_mask(300, 500), 1, 0.7)]
    r = evaluate_instances([(gt, preds)], [1, 2])
    # PR points (ascending score): (2/3, 1), (1/2, 1/2), (1, 1/2), then the artificial (1, 0).
    expected = 2 / 3 * 0.25 + 0.5 * 0.25 + 1 * 0.25 + 1 * 0.25
    assert _ap50(r) == pytest.approx(expected)


def test_tied_scores_form_one_threshold():
    gt = _gt((1, 1, 0, 200), BACKGROUND)
    preds = [Prediction(_mask(0, 200), 1, 0.5), Prediction(_mask(700, 900), 1, 0.5)]
    r = evaluate_instances([(gt, preds)], [1, 2])
    P, R = 1 / 2, 1.0
    assert _ap50(r) == pytest.approx(R * (1 + P) / 2)


def test_iou_must_be_strictly_greater_than_threshold():
    gt = _gt((1, 1, 0, 200))
    # IoU = 100 / 200 = 0.5 exactly: no match at 0.50, a match at 0.25.
    r = evaluate_instances([(gt, [Prediction(_mask(0, 100), 1, 1.0)])], [1])
    assert r.ap50 == 0.0
    assert r.ap25 == pytest.approx(1.0)


def test_empty_class_is_nan_and_missed_class_is_zero():
    gt = _gt((1, 1, 0, 200), (2, 1, 300, 500))
    r = evaluate_instances([(gt, [Prediction(_mask(0, 200), 1, 1.0)])], [1, 2, 3], ["a", "b", "c"])
    assert r.per_class["a"]["ap"] == pytest.approx(1.0)
    assert r.per_class["b"]["ap"] == 0.0
    assert math.isnan(r.per_class["c"]["ap"])
    assert r.ap == pytest.approx(0.5)  # nanmean over a and b
    assert r.group(["a", "c"])["ap"] == pytest.approx(1.0)


def test_prediction_on_void_is_not_a_false_positive():
    gt = _gt((1, 1, 0, 200))
    preds = [Prediction(_mask(0, 200), 1, 0.9), Prediction(_mask(500, 700), 1, 0.95)]  # 500..700 unannotated
    r = evaluate_instances([(gt, preds)], [1])
    assert r.ap50 == pytest.approx(1.0)


def test_small_predictions_and_gt_are_filtered_by_min_region_size():
    gt = _gt((1, 1, 0, 50), (1, 2, 100, 300))
    preds = [Prediction(_mask(0, 50), 1, 0.9), Prediction(_mask(100, 300), 1, 0.8)]
    r = evaluate_instances([(gt, preds)], [1], min_region_size=100)
    assert r.ap50 == pytest.approx(1.0)  # the 50-vertex GT is ignored, so is the 50-vertex prediction
    r10 = evaluate_instances([(gt, preds)], [1], min_region_size=10)
    assert r10.ap50 == pytest.approx(1.0)


def test_duplicate_prediction_on_one_gt_is_a_false_positive_with_the_lower_score():
    gt = _gt((1, 1, 0, 200))
    preds = [Prediction(_mask(0, 200), 1, 0.4), Prediction(_mask(0, 190), 1, 0.9)]
    r = evaluate_instances([(gt, preds)], [1], match_order="input")
    # The GT keeps the higher score 0.9 as its TP; 0.4 becomes a FP. PR points (ascending score):
    # at 0.4 (P 1/2, R 1), at 0.9 (P 1, R 1), artificial (1, 0); recall step widths [0, 1/2, 1/2].
    assert r.ap50 == pytest.approx(0.5 * 0.0 + 1.0 * 0.5 + 1.0 * 0.5)
    assert evaluate_instances([(gt, preds)], [1], match_order="score").ap50 == pytest.approx(r.ap50)


def test_semantic_scores():
    gt = np.array([0, 0, 1, 1, 2, 2, -1])
    pred = np.array([0, 1, 1, 1, 2, 0, 2])
    s = semantic_scores(gt, pred, 3)
    # class 0: tp 1, gt 2, pred 2 → IoU 1/3; class 1: tp 2, gt 2, pred 3 → 2/3; class 2: tp 1, gt 2, pred 1 → 1/2
    assert s["miou"] == pytest.approx((1 / 3 + 2 / 3 + 1 / 2) / 3)
    assert s["macc"] == pytest.approx((0.5 + 1 + 0.5) / 3)


def test_assign_labels_argmax_and_conventions():
    f = np.array([[1.0, 0.0], [0.2, 1.0]])
    t = np.array([[1.0, 0.0], [0.0, 1.0]])
    labels, conf = assign_labels(f, t)
    assert labels.tolist() == [0, 1] and conf[0] == pytest.approx(1.0) and conf[1] < 1.0
    _, ones = assign_labels(f, t, all_ones=True)
    assert ones.tolist() == [1.0, 1.0]


def test_integer_masks_are_masks_or_refused():
    """A uint8 0/1 column (as many mask files store them) scores like the boolean mask; vertex indices
    still work; a per-vertex integer array with other values is refused instead of scored as indices."""
    from search3d_rec.errors import InputError

    gt = _gt((1, 1, 0, 200))
    boolean = evaluate_instances([(gt, [Prediction(_mask(0, 200), 1, 0.3)])], [1])
    as_uint8 = evaluate_instances([(gt, [Prediction(_mask(0, 200).astype(np.uint8), 1, 0.3)])], [1])
    as_indices = evaluate_instances([(gt, [Prediction(np.arange(0, 200), 1, 0.3)])], [1])
    assert boolean.ap == pytest.approx(1.0)
    assert as_uint8.ap == pytest.approx(boolean.ap) and as_indices.ap == pytest.approx(boolean.ap)
    labels = np.where(_mask(0, 200), 7, 0).astype(np.int32)
    with pytest.raises(InputError, match="other than 0/1"):
        evaluate_instances([(gt, [Prediction(labels, 1, 0.3)])], [1])
    with pytest.raises(InputError, match="indices must lie"):
        evaluate_instances([(gt, [Prediction(np.array([5, 1000]), 1, 0.3)])], [1])
