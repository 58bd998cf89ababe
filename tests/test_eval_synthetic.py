"""`search3d-rec eval synthetic`: GT encodings, metric plumbing with perfect features, the CLI table, and
(with the shipped demo weights) quality floors on a held-out room."""

import argparse
import json

import numpy as np
import pytest
from stand_ins import HashEncoder

from loaders import open_scan
from search3d_rec.cli import eval as cli_eval
from search3d_rec.eval import ground_truth as gtc
from search3d_rec.eval import queries, scoring
from search3d_rec.eval import synthetic as ev
from search3d_rec.eval.metrics import evaluate_instances

SMALL = "synthetic:small?seed=1"
VOCAB = cli_eval.synthetic_vocabulary()

@pytest.fixture(scope="module")
def small():
    return open_scan(SMALL)


def test_joint_ids_round_trip(small):
    gt = small.gt
    obj, part = np.array([0, 3, 11]), np.array([0, 7, 2])
    assert gtc.joint_id(0, 0) == 1001 and gtc.joint_id(5, 25) == 6026
    back = gtc.split_joint(gtc.joint_id(obj, part))
    np.testing.assert_array_equal(back[0], obj)
    np.testing.assert_array_equal(back[1], part)

    ids = gtc.part_gt_ids(gt)
    on_part = gt.part_instance >= 0
    assert np.all(ids[~on_part] == 0) and np.all(ids[on_part] > 1000 * 1000)
    o, p = gtc.split_joint(ids[on_part] // 1000)
    np.testing.assert_array_equal(o, gt.object_class[on_part])
    np.testing.assert_array_equal(p, gt.part_class[on_part])
    # one value per GT part instance, instance numbers 1..n within each joint class
    assert len(np.unique(ids[on_part])) == len(np.unique(gt.part_instance[on_part]))
    for joint in np.unique(ids[on_part] // 1000):
        ks = np.unique(ids[ids // 1000 == joint] % 1000)
        np.testing.assert_array_equal(ks, np.arange(1, len(ks) + 1))

    objects = gtc.object_gt_ids(gt)
    on_obj = gt.object_instance >= 0
    np.testing.assert_array_equal(objects[on_obj] // 1000 - 1, gt.object_class[on_obj])
    assert len(np.unique(objects[on_obj])) == len(np.unique(gt.object_instance[on_obj]))


def test_queries_name_the_catalogue(small):
    pq = queries.part_queries(small.gt, VOCAB)
    assert "seat of the chair" in pq.texts and "door of the washing machine" in pq.texts
    assert len(set(pq.class_ids)) == len(pq.class_ids)
    assert queries.material_queries(small.gt, VOCAB).texts[0] == "wooden"
    assert "trash can" in queries.object_queries(small.gt, VOCAB).texts


def test_gt_hierarchy_is_the_gt_parts(small):
    h = gtc.gt_hierarchy(small.mesh, small.gt)
    gt = small.gt
    assert h.num_objects == len(np.unique(gt.object_instance[gt.object_instance >= 0]))
    assert h.num_segments == len(np.unique(gt.part_instance[gt.part_instance >= 0]))
    np.testing.assert_array_equal(h.segment_ids >= 0, gt.part_instance >= 0)
    for s, mask in enumerate(h.segment_masks()):
        assert len(np.unique(gt.part_instance[mask])) == 1
        assert np.all(h.object_ids[mask] == h.segment_object[s])
    assert np.all(np.diff(h.segment_object) >= 0)  # numbered object by object


def _one_hot_oracle(scan):
    """GT hierarchy with one-hot class features and matching text embeddings (perfect features)."""
    gt = scan.gt
    h = gtc.gt_hierarchy(scan.mesh, gt)
    pq, oq = queries.part_queries(gt, VOCAB), queries.object_queries(gt, VOCAB)
    n_obj = len(gt.object_labels)
    dim = n_obj + len(pq.class_ids)
    joint_index = {c: i for i, c in enumerate(pq.class_ids)}
    obj_feat = np.zeros((h.num_objects, dim), np.float32)
    for o, mask in enumerate(h.object_masks()):
        obj_feat[o, gt.object_class[mask[0]]] = 1
    seg_feat = np.zeros((h.num_segments, dim), np.float32)
    for s, mask in enumerate(h.segment_masks()):
        v = mask[0]
        seg_feat[s, n_obj + joint_index[int(gtc.joint_id(gt.object_class[v], gt.part_class[v]))]] = 1
    h.object_features, h.segment_features = obj_feat, seg_feat
    part_text = np.zeros((len(pq.class_ids), dim), np.float32)
    for i, c in enumerate(pq.class_ids):
        part_text[i, gtc.split_joint(c)[0]] = part_text[i, n_obj + i] = 1
    object_text = np.zeros((len(oq.class_ids), dim), np.float32)
    for i, c in enumerate(oq.class_ids):
        object_text[i, c - 1] = 1
    return h, pq, oq, part_text, object_text


def test_perfect_features_give_ap_one(small):
    h, pq, oq, part_text, object_text = _one_hot_oracle(small)
    gt_ids = gtc.part_gt_ids(small.gt)
    for level in ("avg", "segment"):  # "max" ties every part of an object at the object cosine
        preds = scoring.labelled_predictions(h.segment_masks(), scoring.class_scores(h, part_text, level), pq.class_ids)
        res = evaluate_instances([(gt_ids, preds)], pq.class_ids, pq.texts, min_region_size=ev.PART_MIN_REGION)
        assert res.ap == pytest.approx(1.0) and res.ap25 == pytest.approx(1.0), level
    # objects alone cannot tell a chair's seat from its backrest: the hierarchy needs the segment term
    parent_only = scoring.class_scores(h, part_text, "object")[h.segment_object]
    preds = scoring.labelled_predictions(h.segment_masks(), parent_only, pq.class_ids)
    res = evaluate_instances([(gt_ids, preds)], pq.class_ids, pq.texts, min_region_size=ev.PART_MIN_REGION)
    assert res.ap < 0.5
    object_preds = scoring.labelled_predictions(h.object_masks(), scoring.class_scores(h, object_text, "object"), oq.class_ids)
    res = evaluate_instances([(gtc.object_gt_ids(small.gt), object_preds)], oq.class_ids, oq.texts)
    assert res.ap == pytest.approx(1.0)


def test_perfect_features_give_perfect_retrieval(small):
    h, pq, _, part_text, _ = _one_hot_oracle(small)
    gt_ids = gtc.part_gt_ids(small.gt)
    scores = scoring.class_scores(h, part_text, "avg")
    present = set(np.unique(gt_ids[gt_ids > 0] // 1000).tolist())
    ious = [scoring.best_match_iou(h, scores[:, c], gt_ids, cid) for c, cid in enumerate(pq.class_ids) if cid in present]
    assert ious and min(ious) == pytest.approx(1.0)
    absent = next(c for c, cid in enumerate(pq.class_ids) if cid not in present)
    assert np.isnan(scoring.best_match_iou(h, scores[:, absent], gt_ids, pq.class_ids[absent]))
    # precision@k of a per-segment label against itself: every returned segment is relevant
    labels = np.where(h.segment_ids >= 0, h.segment_object[np.maximum(h.segment_ids, 0)], -1)
    rec = scoring.precision_at_k(h, (h.segment_object == 0).astype(float), labels, 0)
    assert rec["precision"] == 1.0 and rec["k"] == min(10, rec["relevant"])


def _args(**kw):
    base = dict(dataset="synthetic", seeds=[1], kind="small", frames=10, encoder="demo", objects="geometric",
                device="cpu", json=False, quiet=True)
    return argparse.Namespace(**{**base, **kw})


def test_run_prints_every_row(capsys):
    assert cli_eval.run(_args(), encoder=HashEncoder()) == 0
    out = capsys.readouterr().out
    for metric in ("oracle: GT part segments", "mIoU / mAcc", "precision@10", "best-match IoU",
                   ev.PAPER_SOURCE[:20], *ev.VARIANTS):
        assert metric in out, metric
    assert "7.9 / 14.5 / 31.5" in out and "49.5" in out and "20.2 / 38.4" in out  # the paper's numbers
    assert "synthetic:small?seed=1&frames=10" in out


def test_run_json_and_bad_seed(capsys):
    from search3d_rec.errors import InputError

    assert cli_eval.run(_args(json=True), encoder=HashEncoder()) == 0
    doc = json.loads(capsys.readouterr().out)
    ours = doc["ours"]
    assert set(ours["ablation"]) == set(ev.VARIANTS + ev.EXTRA_VARIANTS)
    for key in ("part", "oracle", "object"):
        assert 0.0 <= ours[key]["ap25"] <= 1.0
    assert 0.0 <= ours["material"]["miou"] <= 1.0
    assert doc["paper"]["oracle"]["ap"] == 49.5
    with pytest.raises(InputError, match="training rooms"):
        cli_eval.run(_args(seeds=[1000]), encoder=HashEncoder())


@pytest.fixture(scope="module")
def held_out():
    """The benchmark numbers of an unseen room with the shipped demo encoder (skips without its weights)."""
    from search3d_rec.encoders.demo import DEFAULT_WEIGHTS, DemoEncoder

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip("demo encoder weights not present")
    return ev.evaluate_room(open_scan("synthetic:small?seed=7"), DemoEncoder(device="cpu"), VOCAB)


def test_material_retrieval_floor(held_out):
    precision = held_out["retrieval"]["material_precision_at_10"]
    assert max(precision.values()) >= 0.8, precision
    # GT segments are the easier problem over several rooms (seeds 0-2: oracle AP 30.1 vs 17.9), but in one
    # small room merged predicted segments can score as well, so this room only gets a floor.
    assert held_out["oracle"]["ap"] >= 0.15 and held_out["part"]["ap"] >= 0.1
    assert held_out["object"]["ap"] > 0.2


def test_part_retrieval_floor(held_out):
    ious = held_out["retrieval"]["part_best_match_iou"]
    assert held_out["retrieval"]["part_queries_iou_at_least_0.5"] >= 0.5, ious  # at least half


def test_feature_pass_matches_the_pipeline():
    """The one-pass features of the predicted hierarchy equal `run_pipeline`'s (merging off)."""
    from search3d_rec.pipeline import PipelineConfig, run_pipeline

    scan = open_scan("synthetic:small?seed=1&frames=10")
    encoder = HashEncoder()
    config = PipelineConfig(merge=False)
    predicted, oracle = ev.room_features(scan, encoder, config)
    reference = run_pipeline(scan, config, encoder=encoder).hierarchy
    np.testing.assert_array_equal(predicted.segment_ids, reference.segment_ids)
    np.testing.assert_allclose(predicted.object_features, reference.object_features, atol=1e-5)
    np.testing.assert_allclose(predicted.segment_features, reference.segment_features, atol=1e-5)
    assert oracle.segment_features.shape == (oracle.num_segments, encoder.dim)
