"""Calibrate an encoder's semantic-merging threshold on fused segment features of held-out synthetic rooms.

    python examples/calibrate_merge_threshold.py --encoder demo --seeds 500 501 502 [--write]

Merging compares *fused* segment features (means over many views and 2D regions), whose neighbour cosines
sit far above those of single crops, so a threshold calibrated on crops merges almost everything. This
script computes each room's features once, then for every threshold on a grid merges the segments and
scores part AP50 (hierarchical avg search, joint "part of object" queries, as `search3d-rec eval`), and
prints the cosine distribution of neighbouring same-part vs different-part segments. The best threshold
is the one with the highest mean AP50 (ties: the higher threshold, which merges less). `--write` stores
it, with the sweep, in the demo encoder's weights JSON. Seeds must be < 1000 (not training rooms) and
should differ from the seeds tests and benchmarks report on (0–9).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def neighbour_cosines(scan, h, max_distance: float = 0.07) -> tuple[np.ndarray, np.ndarray]:
    """Cosines of neighbouring segment pairs within objects, split into same-part and different-part."""
    from search3d_rec.merging import neighbour_pairs, segment_members

    gt_part = np.asarray(scan.gt.part_instance)
    majority = np.full(h.num_segments, -1)
    for s in range(h.num_segments):
        parts = gt_part[h.segment_ids == s]
        parts = parts[parts >= 0]
        if parts.size:
            majority[s] = np.bincount(parts).argmax()
    members = segment_members(h.segment_ids, h.num_segments)
    pairs, _ = neighbour_pairs(scan.mesh.vertices, members, h.segment_object, max_distance)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    f = h.segment_features
    cos = np.sum(f[pairs[:, 0]] * f[pairs[:, 1]], axis=1)
    same = majority[pairs[:, 0]] == majority[pairs[:, 1]]
    return cos[same], cos[~same]


def sweep(rooms, encoder, thresholds: np.ndarray, config) -> list[dict]:
    """Part AP50 of the merged hierarchy (avg search) per threshold, averaged over the rooms."""
    from search3d_rec.eval_synthetic import class_scores, labelled_predictions, part_gt_ids, part_queries
    from search3d_rec.evaluate import evaluate_instances
    from search3d_rec.merging import merge_segments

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
            merged, _ = merge_segments(scan.mesh, raw, threshold=float(t), max_distance=config.merge_distance)
            preds = labelled_predictions(merged.segment_masks(), class_scores(merged, text, "avg"), pq.class_ids)
            scenes.append((gt_ids, preds))
            segments.append(merged.num_segments)
        result = evaluate_instances(scenes, class_ids, min_region_size=10)
        rows.append({"threshold": round(float(t), 3), "ap": result.ap, "ap50": result.ap50, "ap25": result.ap25,
                     "segments": int(np.mean(segments))})
    return rows


def main(argv: list[str] | None = None) -> int:
    from loaders import open_scan
    from search3d_rec.encoders import get_encoder
    from search3d_rec.eval_synthetic import room_features
    from search3d_rec.pipeline import PipelineConfig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encoder", default="demo")
    parser.add_argument("--seeds", type=int, nargs="+", default=[500, 501, 502])
    parser.add_argument("--kind", default="living_room")
    parser.add_argument("--write", action="store_true", help="store the result in the demo weights' JSON")
    args = parser.parse_args(argv)
    if any(s >= 1000 or s < 10 for s in args.seeds):
        parser.error("use held-out seeds between 10 and 999")

    encoder = get_encoder(args.encoder)
    config = PipelineConfig()
    rooms, same, diff = [], [], []
    for seed in args.seeds:
        scan = open_scan(f"synthetic:{args.kind}?seed={seed}")
        raw, _ = room_features(scan, encoder, config)
        rooms.append((scan, raw))
        s, d = neighbour_cosines(scan, raw, config.merge_distance)
        same.append(s)
        diff.append(d)
        print(f"seed {seed}: {raw.num_segments} segments, {len(s)} same-part and {len(d)} different-part neighbour pairs")
    same, diff = np.concatenate(same), np.concatenate(diff)
    print(f"neighbour cosines  same part: p10 {np.percentile(same, 10):.3f} p50 {np.median(same):.3f}   "
          f"different parts: p50 {np.median(diff):.3f} p90 {np.percentile(diff, 90):.3f}")
    # Coarse below 0.9, fine above: fused features of neighbouring segments mostly sit above 0.9.
    thresholds = np.round(np.concatenate([np.arange(0.70, 0.89, 0.02), np.arange(0.90, 1.0001, 0.005)]), 3)
    rows = sweep(rooms, encoder, thresholds, config)
    for r in rows:
        print(f"threshold {r['threshold']:.3f}: part AP {100 * r['ap']:.1f}  AP50 {100 * r['ap50']:.1f}  "
              f"AP25 {100 * r['ap25']:.1f}  segments {r['segments']}")
    best = max(rows, key=lambda r: (round(r["ap50"], 6), r["threshold"]))
    print(f"best threshold: {best['threshold']:.3f} (AP50 {100 * best['ap50']:.1f})")
    if args.write:
        from search3d_rec.encoders.demo import DEFAULT_WEIGHTS

        meta_path = Path(DEFAULT_WEIGHTS).with_suffix(".json")
        meta = json.loads(meta_path.read_text())
        meta["merge_threshold"] = best["threshold"]
        meta["merge_calibration_fused"] = {
            "seeds": args.seeds, "kind": args.kind, "criterion": "part AP50 (avg), held-out rooms",
            "same_part_median": float(np.median(same)), "different_part_median": float(np.median(diff)),
            "sweep": rows,
        }
        tmp = meta_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=1) + "\n")
        tmp.replace(meta_path)
        print(f"wrote merge_threshold {best['threshold']} to {meta_path.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
