"""Calibrate an encoder's semantic-merging threshold on fused segment features of held-out synthetic rooms.

Merging (paper step ⑤) compares *fused* segment features — means over many views and 2D regions — whose
neighbour cosines sit far above those of single crops, so a threshold read off crop pairs merges almost
everything. Each room's features are computed once; then for every threshold on a grid the segments are
merged and part AP50 is scored (hierarchical avg search, joint "part of object" queries, as
`search3d-rec eval synthetic`). The best threshold has the highest mean AP50 (ties: the higher threshold,
which merges less). The paper's 0.13 is SigLIP's; every other encoder needs its own value.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger("search3d_rec")

DEFAULT_SEEDS = (500, 501, 502)  # held out: below the training rooms, apart from the reported 0–9
# Coarse below 0.9, fine above: fused features of neighbouring segments mostly sit above 0.9.
THRESHOLDS = np.round(np.concatenate([np.arange(0.70, 0.89, 0.02), np.arange(0.90, 1.0001, 0.005)]), 3)


def neighbour_cosines(scan, h, max_distance: float = 0.07) -> tuple[np.ndarray, np.ndarray]:
    """Cosines of neighbouring segment pairs within objects, split into same-part and different-part
    (a segment's part is the ground-truth part most of its vertices belong to)."""
    from search3d_rec.eval.synthetic import segment_majority
    from search3d_rec.segment_features.merging import neighbour_pairs, segment_members

    majority = segment_majority(h, np.asarray(scan.gt.part_instance))
    members = segment_members(h.segment_ids, h.num_segments)
    pairs, _ = neighbour_pairs(scan.mesh.vertices, members, h.segment_object, max_distance)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    f = h.segment_features
    cos = np.sum(f[pairs[:, 0]] * f[pairs[:, 1]], axis=1)
    same = majority[pairs[:, 0]] == majority[pairs[:, 1]]
    return cos[same], cos[~same]


def sweep(rooms, encoder, thresholds: np.ndarray, merge_distance: float) -> list[dict]:
    """Part AP/AP50/AP25 of the merged hierarchy (avg search) per threshold, pooled over the rooms
    (`rooms`: (scan, hierarchy with features, before merging) pairs)."""
    from search3d_rec.eval.metrics import evaluate_instances
    from search3d_rec.eval.synthetic import class_scores, labelled_predictions, part_gt_ids, part_queries
    from search3d_rec.segment_features.merging import merge_segments

    # The queries, their embeddings and the GT ids do not depend on the threshold: once per room.
    per_room = []
    for scan, raw in rooms:
        pq = part_queries(scan.gt)
        text = np.asarray(encoder.encode_texts(pq.texts), dtype=np.float32)
        per_room.append((scan, raw, pq, text, part_gt_ids(scan.gt)))
    class_ids = sorted({c for _, _, pq, _, _ in per_room for c in pq.class_ids})
    rows = []
    for t in thresholds:
        scenes, segments = [], []
        for scan, raw, pq, text, gt_ids in per_room:
            merged, _ = merge_segments(scan.mesh, raw, threshold=float(t), max_distance=merge_distance)
            preds = labelled_predictions(merged.segment_masks(), class_scores(merged, text, "avg"), pq.class_ids)
            scenes.append((gt_ids, preds))
            segments.append(merged.num_segments)
        result = evaluate_instances(scenes, class_ids, min_region_size=10)
        rows.append({"threshold": round(float(t), 3), "ap": result.ap, "ap50": result.ap50, "ap25": result.ap25,
                     "segments": int(np.mean(segments))})
    return rows


def calibrate(encoder, seeds=DEFAULT_SEEDS, kind: str = "living_room", thresholds: np.ndarray = THRESHOLDS
              ) -> dict:
    """{"threshold", "sweep", neighbour-cosine medians, ...} for `encoder` on the rooms `seeds`."""
    from loaders import open_scan
    from search3d_rec.eval.synthetic import room_features
    from search3d_rec.pipeline import PipelineConfig

    config = PipelineConfig()
    rooms, same, diff = [], [], []
    for seed in seeds:
        scan = open_scan(f"synthetic:{kind}?seed={seed}")
        raw, _ = room_features(scan, encoder, config)
        rooms.append((scan, raw))
        s, d = neighbour_cosines(scan, raw, config.merge_distance)
        same.append(s)
        diff.append(d)
        log.info("seed %d: %d segments, %d same-part and %d different-part neighbour pairs", seed,
                 raw.num_segments, len(s), len(d))
    same, diff = np.concatenate(same), np.concatenate(diff)
    rows = sweep(rooms, encoder, thresholds, config.merge_distance)
    best = max(rows, key=lambda r: (round(r["ap50"], 6), r["threshold"]))
    return {"threshold": best["threshold"], "seeds": list(seeds), "kind": kind,
            "criterion": "part AP50 (avg), held-out rooms", "same_part_median": float(np.median(same)),
            "different_part_median": float(np.median(diff)), "same_part_p10": float(np.percentile(same, 10)),
            "different_part_p90": float(np.percentile(diff, 90)), "sweep": rows}
