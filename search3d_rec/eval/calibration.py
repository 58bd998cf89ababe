"""Scoring of a merge-threshold sweep on fused segment features (no loaders: rooms are passed in).

Merging (paper step ⑤) compares *fused* segment features — means over many views and 2D regions — whose
neighbour cosines sit far above those of single crops, so a threshold read off crop pairs merges almost
everything. For every threshold on a grid the segments are merged and part AP50 is scored (hierarchical
avg search, joint "part of object" queries, as `search3d-rec eval synthetic`).
"""

from __future__ import annotations

import numpy as np

from search3d_rec.eval.ground_truth import part_gt_ids
from search3d_rec.eval.metrics import evaluate_instances
from search3d_rec.eval.queries import Vocabulary, part_queries
from search3d_rec.eval.scoring import class_scores, labelled_predictions, segment_majority
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.segment_features.merging import merge_segments, neighbour_pairs, segment_members

# Coarse below 0.9, fine above: fused features of neighbouring segments mostly sit above 0.9.
THRESHOLDS = np.round(np.concatenate([np.arange(0.70, 0.89, 0.02), np.arange(0.90, 1.0001, 0.005)]), 3)


def neighbour_cosines(scan, h: Hierarchy, max_distance: float = 0.07) -> tuple[np.ndarray, np.ndarray]:
    """Cosines of neighbouring segment pairs within objects, split into same-part and different-part
    (a segment's part is the ground-truth part most of its vertices belong to)."""
    majority = segment_majority(h, np.asarray(scan.gt.part_instance))
    members = segment_members(h.segment_ids, h.num_segments)
    pairs, _ = neighbour_pairs(scan.mesh.vertices, members, h.segment_object, max_distance)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    f = h.segment_features
    cos = np.sum(f[pairs[:, 0]] * f[pairs[:, 1]], axis=1)
    same = majority[pairs[:, 0]] == majority[pairs[:, 1]]
    return cos[same], cos[~same]


def sweep(
    rooms, encoder, thresholds: np.ndarray, merge_distance: float, vocabulary: Vocabulary
) -> list[dict]:
    """Part AP/AP50/AP25 of the merged hierarchy (avg search) per threshold, pooled over the rooms
    (`rooms`: (scan, hierarchy with features, before merging) pairs)."""
    # The queries, their embeddings and the GT ids do not depend on the threshold: once per room.
    per_room = []
    for scan, raw in rooms:
        pq = part_queries(scan.gt, vocabulary)
        text = np.asarray(encoder.encode_texts(pq.texts), dtype=np.float32)
        per_room.append((scan, raw, pq, text, part_gt_ids(scan.gt)))
    class_ids = sorted({c for _, _, pq, _, _ in per_room for c in pq.class_ids})
    rows = []
    for t in thresholds:
        scenes, segments = [], []
        for scan, raw, pq, text, gt_ids in per_room:
            merged, _ = merge_segments(scan.mesh, raw, threshold=float(t), max_distance=merge_distance)
            preds = labelled_predictions(
                merged.segment_masks(), class_scores(merged, text, "avg"), pq.class_ids
            )
            scenes.append((gt_ids, preds))
            segments.append(merged.num_segments)
        result = evaluate_instances(scenes, class_ids, min_region_size=10)
        rows.append(
            {
                "threshold": round(float(t), 3),
                "ap": result.ap,
                "ap50": result.ap50,
                "ap25": result.ap25,
                "segments": int(np.mean(segments)),
            }
        )
    return rows


def best_threshold(rows: list[dict]) -> dict:
    """The sweep row with the highest AP50 (ties: the higher threshold, which merges less)."""
    return max(rows, key=lambda r: (round(r["ap50"], 6), r["threshold"]))
