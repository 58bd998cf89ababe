"""`search3d-rec eval synthetic`: the method's benchmark tables on procedural rooms with ground truth.

A miniature of the paper's evaluation (Takmaz et al., RA-L 2025), run on rooms of `loaders.synthetic`
(seeds below `TRAIN_SEED_START`, which the demo encoder never saw):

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

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError
from search3d_rec.eval.metrics import Prediction, evaluate_instances, nanmean, semantic_scores
from search3d_rec.eval.proposals import gt_instances, proposal_counts, proposal_summary
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.pipeline import PipelineConfig, limit_frames
from search3d_rec.scan import GroundTruth, Mesh, Scan

PART_MIN_REGION = 10  # MultiScan parts and OV parts
OBJECT_MIN_REGION = 100
TOP = 10  # results looked at per retrieval query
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


# ------------------------------------------------------------------------------- ground-truth encodings


def joint_id(object_class, part_class):
    """Joint (object, part) class id, ``(object_class + 1) * 1000 + part_class + 1`` (arrays too)."""
    return (np.asarray(object_class) + 1) * 1000 + np.asarray(part_class) + 1


def split_joint(joint) -> tuple:
    """(object_class, part_class) of a joint id; the inverse of `joint_id`."""
    joint = np.asarray(joint)
    return joint // 1000 - 1, joint % 1000 - 1


def _instance_values(labels: np.ndarray, instance: np.ndarray) -> np.ndarray:
    """Per vertex ``label * 1000 + k`` with k = 1, 2, … per instance within its label; 0 where instance < 0."""
    out = np.zeros(instance.shape[0], dtype=np.int64)
    has = np.flatnonzero(instance >= 0)
    ids, first, inverse = np.unique(instance[has], return_index=True, return_inverse=True)
    label = np.asarray(labels)[has][first].astype(np.int64)
    rank = np.zeros(len(ids), dtype=np.int64)
    seen: dict[int, int] = {}
    for i, c in enumerate(label.tolist()):
        seen[c] = seen.get(c, 0) + 1
        rank[i] = seen[c]
    if rank.size and rank.max() >= 1000:
        raise InputError("more than 999 instances of one class; the GT encoding label*1000+k overflows")
    out[has] = label[inverse] * 1000 + rank[inverse]
    return out


def part_gt_ids(gt: GroundTruth) -> np.ndarray:
    """Per-vertex OV-part GT, ``joint_id * 1000 + k`` (0 = no part: structure)."""
    return _instance_values(joint_id(gt.object_class, gt.part_class), gt.part_instance)


def object_gt_ids(gt: GroundTruth) -> np.ndarray:
    """Per-vertex object GT, ``(object_class + 1) * 1000 + k`` (0 = structure)."""
    return _instance_values(np.asarray(gt.object_class) + 1, gt.object_instance)


def gt_hierarchy(mesh: Mesh, gt: GroundTruth) -> Hierarchy:
    """The oracle tree: GT objects (ascending instance id) whose segments are their GT parts."""
    inst, part = np.asarray(gt.object_instance), np.asarray(gt.part_instance)
    if inst.shape != (mesh.num_vertices,):
        raise InputError(f"ground truth has {inst.shape[0]} vertices, the mesh {mesh.num_vertices}")
    objects = np.unique(inst[inst >= 0])
    object_ids = np.where(inst >= 0, np.searchsorted(objects, inst), -1).astype(np.int32)
    has = part >= 0
    parts, first = np.unique(part[has], return_index=True)
    owner = object_ids[has][first]
    order = np.lexsort((parts, owner))  # segments numbered object by object
    new_id = np.empty(len(parts), dtype=np.int32)
    new_id[order] = np.arange(len(parts), dtype=np.int32)
    segment_ids = np.full(mesh.num_vertices, -1, dtype=np.int32)
    segment_ids[has] = new_id[np.searchsorted(parts, part[has])]
    return Hierarchy(object_ids, segment_ids, owner[order].astype(np.int32), len(objects),
                     params={"object_backend": "gt", "segments": "gt parts"})


# ------------------------------------------------------------------------------------------ queries


@dataclass(frozen=True)
class QuerySet:
    """Query texts and the class id each one stands for (same order)."""

    texts: list[str]
    class_ids: list[int]


def part_queries(gt: GroundTruth) -> QuerySet:
    """Every (object, part) pair of the synthetic catalogue: "seat of the chair" → its joint id."""
    from loaders.synthetic import OBJECT_PARTS

    texts, ids = [], []
    for obj, parts in OBJECT_PARTS.items():
        for p in parts:
            texts.append(f"{p} of the {obj}")
            ids.append(int(joint_id(gt.object_labels.index(obj), gt.part_labels.index(p))))
    return QuerySet(texts, ids)


def object_queries(gt: GroundTruth) -> QuerySet:
    """Every furniture class of the catalogue ("chair", "washing machine") → object_class + 1."""
    from loaders.synthetic import OBJECT_PARTS

    return QuerySet(list(OBJECT_PARTS), [gt.object_labels.index(o) + 1 for o in OBJECT_PARTS])


def material_queries(gt: GroundTruth) -> QuerySet:
    """One adjective per material ("wooden", "metal", …, "painted" for plaster) → material index."""
    from loaders.synthetic import MATERIAL_ADJECTIVES

    return QuerySet([MATERIAL_ADJECTIVES[m] for m in gt.material_labels], list(range(len(gt.material_labels))))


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


def attach_object_features(scan: Scan, h: Hierarchy, encoder, config: PipelineConfig, positions: np.ndarray) -> None:
    """Step 4 of the pipeline for `h`: top-K views → multi-level crops → mean embedding per object."""
    from search3d_rec.object_features import encode, views

    views = views.object_views(scan, h.object_ids, h.num_objects, positions,
                                    depth_tol=config.object_depth_tol, top_k=config.top_k_views)
    h.object_features = encode.object_features(scan, views, encoder, levels=config.crop_levels,
                                                 ratio=config.crop_ratio)


def fused_segment_features(scan: Scan, mesh: Mesh, hierarchies: list[Hierarchy], encoder,
                           config: PipelineConfig, positions: np.ndarray) -> list[np.ndarray]:
    """Step 5 of the pipeline for several segmentations of one mesh, in one pass over the frames.

    Vertices are grouped into cells of the common refinement (same segment in every hierarchy); the
    fused sums per cell, added up per segment, are exactly each hierarchy's fused sums.
    """
    from search3d_rec.segment_features import fusion, segments2d

    ids = np.stack([np.asarray(h.segment_ids, dtype=np.int64) for h in hierarchies], axis=1)
    keep = np.flatnonzero((ids >= 0).any(axis=1))
    cells, cell_of = np.unique(ids[keep], axis=0, return_inverse=True)
    cell_of = cell_of.reshape(-1)
    acc = fusion.fused_sums(scan, mesh.vertices[keep], cell_of, len(cells), positions, encoder,
                              segments2d.get_segmenter(config.segments2d), config.segment_depth_rel_tol,
                              config.segment_border)
    out = []
    for j, h in enumerate(hierarchies):
        owner = cells[:, j]
        sums = np.zeros((h.num_segments, acc.shape[1]))
        np.add.at(sums, owner[owner >= 0], acc[owner >= 0])
        out.append(normalize_rows(sums))
    return out


def room_features(scan: Scan, encoder, config: PipelineConfig) -> tuple[Hierarchy, Hierarchy]:
    """(predicted hierarchy before merging, oracle GT-part hierarchy), both with features."""
    from search3d_rec import objects
    from search3d_rec.hierarchy import build_hierarchy
    from search3d_rec.object_features import views

    if scan.mesh is None or scan.gt is None:
        raise InputError(f"{scan.source}: evaluation needs a scene mesh and ground truth (a synthetic room)")
    scan = limit_frames(scan, config.max_frames)
    scan, mesh = cached_frames(scan), scan.mesh
    proposals = objects.propose_objects(mesh, config.objects, gt=scan.gt, scan=scan)
    if not proposals.masks:
        raise InputError(f"{scan.source}: no object found (objects backend {config.objects!r})")
    predicted = build_hierarchy(mesh, proposals, k=config.segment_k, min_vertices=config.segment_min_vertices,
                                cleanup_min=config.cleanup_min_vertices)
    oracle = gt_hierarchy(mesh, scan.gt)
    positions = views.sample_positions(len(scan), config.frame_step)
    for h in (predicted, oracle):
        attach_object_features(scan, h, encoder, config, positions)
    predicted.segment_features, oracle.segment_features = fused_segment_features(
        scan, mesh, [predicted, oracle], encoder, config, positions)
    return predicted, oracle


# ----------------------------------------------------------------------------------------- scoring


def class_scores(h: Hierarchy, text: np.ndarray, level: str) -> np.ndarray:
    """(K, C) score of every object (level "object") or segment ("segment": its cosine alone; "avg" or
    "max": the hierarchical score) for every class text embedding."""
    from search3d_rec.search import SearchIndex, normalize

    index = SearchIndex.from_hierarchy(h)
    text = normalize(text)[0]
    if level == "object":
        return index.cosines(text, index.object_matrix, index.object_valid).T
    if level == "segment":
        return index.cosines(text, index.segment_matrix, index.segment_valid).T
    names = [f"class {i}" for i in range(len(text))]
    results = index.search(text, names, target="segment", mode=level, top=1)
    return np.stack([r.segment_scores for r in results], axis=1)


def labelled_predictions(masks: list[np.ndarray], scores: np.ndarray, class_ids: list[int],
                         all_ones: bool = False) -> list[Prediction]:
    """One prediction per mask: the argmax class, confidence = its score (or 1.0)."""
    best = np.argmax(scores, axis=1) if len(masks) else np.zeros(0, dtype=np.int64)
    ids = np.asarray(class_ids)
    return [Prediction(m, int(ids[b]), 1.0 if all_ones else float(scores[i, b]))
            for i, (m, b) in enumerate(zip(masks, best, strict=True))]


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


def precision_at_k(h: Hierarchy, scores: np.ndarray, vertex_label: np.ndarray, label: int, k: int = TOP) -> dict:
    """Precision of the k best segments for `label`, a segment counting when its majority vertex label is
    `label`; k is capped at the number of such segments (none: precision NaN)."""
    from search3d_rec.search import top_indices

    majority = segment_majority(h, vertex_label)
    relevant = int(np.count_nonzero(majority == label))
    if relevant == 0:
        return {"precision": math.nan, "k": 0, "relevant": 0}
    kk = min(k, relevant)
    top = top_indices(scores, kk)
    return {"precision": float(np.mean(majority[top] == label)), "k": kk, "relevant": relevant}


def best_match_iou(h: Hierarchy, scores: np.ndarray, gt_ids: np.ndarray, class_id: int, k: int = TOP) -> float:
    """Best IoU between any of the k best segments and any GT instance of `class_id` (NaN: none in GT)."""
    from search3d_rec.search import top_indices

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


def room_predictions(scan: Scan, encoder, config: PipelineConfig) -> RoomEval:
    """One feature pass over a room, then every variant's predictions and the retrieval numbers."""
    from search3d_rec.segment_features.merging import merge_segments

    started = time.perf_counter()
    gt = scan.gt
    if gt is None:
        raise InputError(f"{scan.source}: no ground truth; evaluate on synthetic rooms")
    pq, oq, mq = part_queries(gt), object_queries(gt), material_queries(gt)
    part_text, object_text, material_text = _embed(encoder, pq), _embed(encoder, oq), _embed(encoder, mq)
    raw, oracle = room_features(scan, encoder, config)
    threshold = config.merge_threshold if config.merge_threshold is not None else encoder.merge_threshold
    merged, merges = merge_segments(scan.mesh, raw, threshold=threshold, max_distance=config.merge_distance)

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


def summarize(rooms: list[RoomEval], gt: GroundTruth) -> dict:
    """Benchmark numbers over rooms (AP pooled over all rooms' instances; retrieval averaged)."""
    pq, oq = part_queries(gt), object_queries(gt)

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


def evaluate_room(scan: Scan, encoder, config: PipelineConfig | None = None) -> dict:
    """The benchmark numbers of one room (see `summarize`)."""
    return summarize([room_predictions(scan, encoder, config or PipelineConfig())], scan.gt)


# ---------------------------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", choices=["synthetic"], help="which benchmark")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="room seeds (below 1000)")
    p.add_argument("--kind", default="living_room", help="synthetic room kind")
    p.add_argument("--frames", type=int, default=None, help="frames per room (default: the kind's)")
    p.add_argument("--encoder", default="demo", help="encoder spec (the demo encoder knows the rooms' words)")
    p.add_argument("--objects", default="geometric", choices=["geometric", "views", "gt"], help="object proposals")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")


def room_uri(kind: str, seed: int, frames: int | None, sensor: str = "clean") -> str:
    return (f"synthetic:{kind}?seed={seed}" + (f"&frames={frames}" if frames else "")
            + (f"&sensor={sensor}" if sensor != "clean" else ""))


def run(args: argparse.Namespace, encoder=None) -> int:
    """Evaluate the rooms, print the table (or JSON); `encoder` overrides `--encoder` (tests)."""
    from loaders import open_scan
    from loaders.synthetic import TRAIN_SEED_START

    bad = [s for s in args.seeds if not 0 <= s < TRAIN_SEED_START]
    if bad:
        raise InputError(f"seeds must lie in [0, {TRAIN_SEED_START}) (seeds from {TRAIN_SEED_START} on are the "
                         f"demo encoder's training rooms); got {bad}")
    if args.frames is not None and args.frames < 1:
        raise InputError("--frames must be at least 1")
    config = PipelineConfig(encoder=args.encoder, objects=args.objects, device=args.device)
    if encoder is None:
        from search3d_rec.encoders import get_encoder

        encoder = get_encoder(args.encoder, device=args.device)
    quiet = getattr(args, "quiet", False) or args.json
    rooms, gt = [], None
    for seed in args.seeds:
        scan = open_scan(room_uri(args.kind, seed, args.frames))
        rooms.append(room_predictions(scan, encoder, config))
        gt = scan.gt
        if not quiet:
            print(f"evaluated {scan.source} in {rooms[-1].seconds:.0f} s", file=sys.stderr)
    summary = summarize(rooms, gt)
    summary["setup"] = {"kind": args.kind, "seeds": list(args.seeds), "frames": args.frames,
                        "encoder": getattr(encoder, "name", args.encoder), "objects": args.objects}
    if args.json:
        print(json.dumps({"ours": _json_safe(summary), "paper": PAPER, "paper_source": PAPER_SOURCE}, indent=2))
    else:
        print(format_table(summary))
    return 0


def _json_safe(value):
    """NaN → None (JSON has no NaN); numpy scalars → Python."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _pct(value: float) -> str:
    return "–" if value is None or math.isnan(value) else f"{100 * value:.1f}"


def _triple(d: dict, percent: bool = True) -> str:
    keys = [k for k in ("ap", "ap50", "ap25") if k in d]
    return " / ".join(_pct(d[k]) if percent else f"{d[k]:.1f}" for k in keys)


def table_rows(s: dict) -> list[tuple[str, str, str, str]]:
    """(section, metric, ours, paper) rows of the benchmark table; percentages."""
    paper = PAPER
    rows = [
        ("parts (joint queries)", "AP / AP50 / AP25, seg. + hierarchy (avg), score conf.",
         _triple(s["part"]), _triple(paper["part"], False)),
        ("parts (joint queries)", "AP / AP50 / AP25, confidence 1.0", _triple(s["part_all_ones"]), ""),
        ("parts (joint queries)", "oracle: GT part segments, AP / AP50 / AP25", _triple(s["oracle"]),
         f"{paper['oracle']['ap']:.1f}"),
    ]
    for name in VARIANTS + EXTRA_VARIANTS:
        rows.append(("ablation (part AP / AP50 / AP25)", name, _triple(s["ablation"][name]),
                     _triple(paper["ablation"][name], False) if name in paper["ablation"] else ""))
    rows += [
        ("objects", "AP / AP50 / AP25, score conf.", _triple(s["object"]), _triple(paper["object"], False)),
        ("objects", "AP / AP50 / AP25, confidence 1.0", _triple(s["object_all_ones"]), ""),
        ("objects", "proposals recall / precision @ IoU 0.5 (class-agnostic)",
         f"{_pct(s['proposals']['recall50'])} / {_pct(s['proposals']['precision50'])}", ""),
        ("materials", "mIoU / mAcc (object vertices)",
         f"{_pct(s['material']['miou'])} / {_pct(s['material']['macc'])}",
         f"{paper['material']['miou']:.1f} / {paper['material']['macc']:.1f}"),
    ]
    ret = s["retrieval"]
    rows.append(("retrieval", "material precision@10, mean", _pct(ret["material_precision_at_10_mean"]), ""))
    for q, v in ret["material_precision_at_10"].items():
        rows.append(("retrieval", f"  precision@10 {q!r}", _pct(v), ""))
    rows.append(("retrieval", "part query best-match IoU (top 10), mean", _pct(ret["part_best_match_iou_mean"]), ""))
    rows.append(("retrieval", "part queries with best-match IoU ≥ 0.5", _pct(ret["part_queries_iou_at_least_0.5"]), ""))
    for q, v in ret["part_best_match_iou"].items():
        rows.append(("retrieval", f"  best-match IoU {q!r}", _pct(v), ""))
    return rows


def format_table(s: dict) -> str:
    """The benchmark as one rich table (percent), the paper's numbers beside ours."""
    from rich.console import Console
    from rich.table import Table

    setup = s.get("setup", {})
    title = (f"Search3D on synthetic {setup.get('kind', '')} rooms, seeds {setup.get('seeds', '')}, "
             f"encoder {setup.get('encoder', '')}, objects {setup.get('objects', '')} (percent)")
    table = Table(title=title, title_justify="left")
    table.add_column("metric")
    table.add_column("ours", justify="right")
    table.add_column(PAPER_SOURCE, justify="right")
    section = None
    for sec, metric, ours, paper in table_rows(s):
        if sec != section:
            if section is not None:
                table.add_section()
            table.add_row(f"[bold]{sec}[/bold]", "", "")
            section = sec
        table.add_row(metric, ours, paper)
    console = Console(width=130, record=True)
    with console.capture() as capture:
        console.print(table)
    rooms = ", ".join(f"{r['name']}: {r['objects']} objects, {r['segments']}→{r['segments after merging']} "
                      f"segments, {r['seconds']:.0f} s" for r in s.get("rooms", []))
    return capture.get().rstrip() + ("\n" + rooms if rooms else "")
