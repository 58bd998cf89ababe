"""The synthetic benchmark's numbers (`search3d-rec eval synthetic` prints them): procedural rooms with ground truth.

A miniature of the paper's evaluation (Takmaz et al., RA-L 2025), run on procedural rooms (seeds the demo
encoder never saw; the command line opens them and passes the world's `Vocabulary` in):

* **Part AP** with joint "part of object" queries, as MultiScan's open-vocabulary part protocol: one class
  per (object class, part class) pair of the synthetic catalogue, query text "seat of the chair"; every
  predicted segment takes the argmax class under the hierarchical score (mean of the object and segment
  cosines) and that score as its confidence (the all-1.0 convention is reported too). GT per vertex is
  ``joint_id * 1000 + k`` with ``joint_id = (object_class + 1) * 1000 + part_class + 1``; min region 10.
* **Oracle**: the same, with the GT parts as segments (and GT objects as their parents), our features.
* **Ablation**: segments only (no merging, segment cosine alone) → + merging → + hierarchy (max) →
  + hierarchy (avg), and (not in the paper) hierarchy (avg) without merging. Features are computed once
  per room; only merging and scoring change.
* **Object AP**: every predicted object takes the argmax object class ("chair", "table", …) of its feature;
  GT ``(object_class + 1) * 1000 + instance + 1``; min region 100.
* **Material mIoU / mAcc**: every vertex of a segment takes the argmax material query ("wooden", "metal",
  …, the catalogue's adjectives) under the hierarchical score. Scored on object vertices only: floor,
  walls and ceiling are no objects in the hierarchy (the paper's 3RScan labels are per object too);
  object vertices outside every predicted object count as wrong.
* **Retrieval** (per query): material precision@10 — the fraction of the 10 best segments whose majority
  GT material is the queried one, with k capped at the number of such segments in the room; part-query
  best-match IoU — the best IoU between any of the 10 best segments and any GT part of the queried class.

One feature pass per room computes the predicted and the oracle hierarchy's features together: object
features per hierarchy, segment features fused once over the common refinement of both segmentations
(a segment feature is a sum over its vertices, so the cells' sums add up to either hierarchy's sums).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.eval.ground_truth import gt_hierarchy, object_gt_ids, part_gt_ids
from search3d_rec.eval.metrics import Prediction, evaluate_instances, nanmean, semantic_scores
from search3d_rec.eval.proposals import gt_instances, proposal_counts, proposal_summary
from search3d_rec.eval.queries import QuerySet, Vocabulary, material_queries, object_queries, part_queries
from search3d_rec.eval.scoring import (
    best_match_iou,
    class_scores,
    labelled_predictions,
    material_vertex_labels,
    precision_at_k,
)
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.pipeline import (
    PipelineConfig,
    limit_frames,
    sampled_positions,
    step_merging,
    step_object_features,
    step_objects,
    step_segment_features,
    step_segments,
)
from search3d_rec.scan import GroundTruth, Scan

PART_MIN_REGION = 10  # MultiScan parts and OV parts
OBJECT_MIN_REGION = 100
VARIANTS = ("segments", "+ merging", "+ hierarchy (max)", "+ hierarchy (avg)")
EXTRA_VARIANTS = ("hierarchy (avg), no merging",)  # not in the paper: isolates what merging adds

# The paper's numbers (percent), on real scans with SigLIP: another dataset and another model.
PAPER_SOURCE = "paper, MultiScan/3RScan, SigLIP — another dataset and model"
PAPER = {
    "part": {"ap": 7.9, "ap50": 14.5, "ap25": 31.5},  # MultiScan OV parts, Search3D
    "oracle": {"ap": 49.5},  # MultiScan, GT part segments
    "ablation": {
        "segments": {"ap": 4.7, "ap50": 8.2, "ap25": 17.6},
        "+ merging": {"ap": 6.6, "ap50": 11.4, "ap25": 23.7},
        "+ hierarchy (max)": {"ap": 7.5, "ap50": 13.5, "ap25": 28.4},
        "+ hierarchy (avg)": {"ap": 7.9, "ap50": 14.5, "ap25": 31.5},
    },
    "object": {"ap": 18.1, "ap50": 26.3, "ap25": 33.5},  # MultiScan objects
    "material": {"miou": 20.2, "macc": 38.4},  # 3RScan materials
}


# ----------------------------------------------------------------------------------- feature pass


def cached_frames(scan: Scan) -> Scan:
    """The same scan, each frame rendered/read once and kept (only the sampled frames are ever read)."""
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    read = scan.read_pixels

    def reader(info):
        if info.index not in cache:
            cache[info.index] = read(info)
        return cache[info.index]

    return scan.with_reader(reader)


def room_features(scan: Scan, encoder, config: PipelineConfig) -> tuple[Hierarchy, Hierarchy]:
    """(predicted hierarchy before merging, oracle GT-part hierarchy), both with features: the pipeline's
    steps ②–⑤ (without merging), the segment features of both hierarchies fused in one pass."""
    if scan.mesh is None or scan.gt is None:
        raise InputError(f"{scan.source}: evaluation needs a scene mesh and ground truth (a synthetic room)")
    scan = cached_frames(limit_frames(scan, config.max_frames))
    mesh = scan.mesh
    predicted = step_segments(mesh, step_objects(scan, mesh, config), config)
    oracle = gt_hierarchy(mesh, scan.gt)
    positions = sampled_positions(scan, config)
    for h in (predicted, oracle):
        step_object_features(scan, h, positions, encoder, config)
    predicted.segment_features, oracle.segment_features = step_segment_features(
        scan, mesh, [predicted, oracle], positions, encoder, config)
    return predicted, oracle


# --------------------------------------------------------------------------------- rooms → metrics


@dataclass
class RoomEval:
    """Everything one room contributes to the benchmark (GT encodings, predictions, retrieval)."""

    name: str
    part_gt: np.ndarray
    object_gt: np.ndarray
    part_preds: dict[str, list[Prediction]]  # variant → predictions (score confidence)
    part_preds_ones: list[Prediction]  # the method (merged, avg) with confidence 1.0
    oracle_preds: list[Prediction]
    object_preds: list[Prediction]
    object_preds_ones: list[Prediction]
    material_gt: np.ndarray  # per vertex, -1 = ignored
    material_pred: np.ndarray
    material_precision: dict[str, dict] = field(default_factory=dict)  # query → precision@k record
    part_iou: dict[str, float] = field(default_factory=dict)  # query → best-match IoU
    counts: dict[str, int] = field(default_factory=dict)
    proposals: dict[str, int] = field(default_factory=dict)  # class-agnostic matches at IoU 0.5
    seconds: float = 0.0


def _embed(encoder, queries: QuerySet) -> np.ndarray:
    for q in queries.texts:
        encoder.check_query(q)
    return np.asarray(encoder.encode_texts(queries.texts), dtype=np.float32)


def room_predictions(scan: Scan, encoder, config: PipelineConfig, vocabulary: Vocabulary) -> RoomEval:
    """One feature pass over a room, then every variant's predictions and the retrieval numbers."""
    started = time.perf_counter()
    gt = scan.gt
    if gt is None:
        raise InputError(f"{scan.source}: no ground truth; evaluate on synthetic rooms")
    pq, oq, mq = (f(gt, vocabulary) for f in (part_queries, object_queries, material_queries))
    part_text, object_text, material_text = _embed(encoder, pq), _embed(encoder, oq), _embed(encoder, mq)
    raw, oracle = room_features(scan, encoder, config)
    merged, merges = step_merging(scan.mesh, raw, encoder, config)

    part_gt = part_gt_ids(gt)
    variants = {"segments": (raw, "segment"), "+ merging": (merged, "segment"),
                "+ hierarchy (max)": (merged, "max"), "+ hierarchy (avg)": (merged, "avg"),
                "hierarchy (avg), no merging": (raw, "avg")}
    part_preds = {name: labelled_predictions(h.segment_masks(), class_scores(h, part_text, level), pq.class_ids)
                  for name, (h, level) in variants.items()}
    avg_scores = class_scores(merged, part_text, "avg")
    object_scores = class_scores(raw, object_text, "object")
    material_scores = class_scores(merged, material_text, "avg")
    on_object = np.asarray(gt.object_instance) >= 0
    room = RoomEval(
        name=scan.source,
        part_gt=part_gt,
        object_gt=object_gt_ids(gt),
        part_preds=part_preds,
        part_preds_ones=labelled_predictions(merged.segment_masks(), avg_scores, pq.class_ids, all_ones=True),
        oracle_preds=labelled_predictions(oracle.segment_masks(), class_scores(oracle, part_text, "avg"),
                                          pq.class_ids),
        object_preds=labelled_predictions(raw.object_masks(), object_scores, oq.class_ids),
        object_preds_ones=labelled_predictions(raw.object_masks(), object_scores, oq.class_ids, all_ones=True),
        material_gt=np.where(on_object, gt.material, -1),
        material_pred=material_vertex_labels(merged, material_scores),
        counts={"objects": raw.num_objects, "segments": raw.num_segments, "merges": len(merges),
                "segments after merging": merged.num_segments, "gt parts": oracle.num_segments},
    )
    room.proposals = proposal_counts(gt_instances(room.object_gt), raw.object_masks())
    for c, text in enumerate(mq.texts):
        record = precision_at_k(merged, material_scores[:, c], np.asarray(gt.material), c)
        if record["relevant"]:
            room.material_precision[text] = record
    present = set(np.unique(part_gt[part_gt > 0] // 1000).tolist())
    for c, (text, cid) in enumerate(zip(pq.texts, pq.class_ids, strict=True)):
        if cid in present:
            room.part_iou[text] = best_match_iou(merged, avg_scores[:, c], part_gt, cid)
    room.seconds = time.perf_counter() - started
    return room


def _ap(result) -> dict:
    return {"ap": result.ap, "ap50": result.ap50, "ap25": result.ap25,
            "per_class": {k: v for k, v in result.per_class.items() if not math.isnan(v["ap"])}}


def summarize(rooms: list[RoomEval], gt: GroundTruth, vocabulary: Vocabulary) -> dict:
    """Benchmark numbers over rooms (AP pooled over all rooms' instances; retrieval averaged)."""
    pq, oq = part_queries(gt, vocabulary), object_queries(gt, vocabulary)

    def part_ap(preds_of, order: str = "score") -> dict:
        scenes = [(r.part_gt, preds_of(r)) for r in rooms]
        return _ap(evaluate_instances(scenes, pq.class_ids, pq.texts, min_region_size=PART_MIN_REGION,
                                      match_order=order))

    def object_ap(preds_of, order: str = "score") -> dict:
        scenes = [(r.object_gt, preds_of(r)) for r in rooms]
        return _ap(evaluate_instances(scenes, oq.class_ids, oq.texts, min_region_size=OBJECT_MIN_REGION,
                                      match_order=order))

    material = semantic_scores(np.concatenate([r.material_gt for r in rooms]),
                               np.concatenate([r.material_pred for r in rooms]), len(gt.material_labels))
    precision: dict[str, list[float]] = {}
    ious: dict[str, list[float]] = {}
    for r in rooms:
        for q, rec in r.material_precision.items():
            precision.setdefault(q, []).append(rec["precision"])
        for q, v in r.part_iou.items():
            ious.setdefault(q, []).append(v)
    precision_mean = {q: nanmean(v) for q, v in precision.items()}
    iou_mean = {q: nanmean(v) for q, v in ious.items()}
    return {
        "part": part_ap(lambda r: r.part_preds["+ hierarchy (avg)"]),
        "part_all_ones": part_ap(lambda r: r.part_preds_ones, order="input"),
        "oracle": part_ap(lambda r: r.oracle_preds),
        "ablation": {name: part_ap(lambda r, name=name: r.part_preds[name]) for name in VARIANTS + EXTRA_VARIANTS},
        "object": object_ap(lambda r: r.object_preds),
        "object_all_ones": object_ap(lambda r: r.object_preds_ones, order="input"),
        "proposals": proposal_summary([r.proposals for r in rooms]),
        "material": {"miou": material["miou"], "macc": material["macc"],
                     "per_class_iou": dict(zip(gt.material_labels, material["per_class_iou"].tolist(), strict=True))},
        "retrieval": {
            "material_precision_at_10": precision_mean,
            "material_precision_at_10_mean": nanmean(precision_mean.values()),
            "part_best_match_iou": iou_mean,
            "part_best_match_iou_mean": nanmean(iou_mean.values()),
            "part_queries_iou_at_least_0.5": nanmean([float(v >= 0.5) for v in iou_mean.values()]),
        },
        "rooms": [{"name": r.name, "seconds": round(r.seconds, 1), **r.counts} for r in rooms],
    }


def evaluate_room(scan: Scan, encoder, vocabulary: Vocabulary, config: PipelineConfig | None = None) -> dict:
    """The benchmark numbers of one room (see `summarize`)."""
    return summarize([room_predictions(scan, encoder, config or PipelineConfig(), vocabulary)], scan.gt, vocabulary)
