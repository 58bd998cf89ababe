"""Ground-truth readers on fixtures written in the benchmarks' exact formats."""

import json

import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.eval.datasets import (
    decode_multiscan_ov_part,
    encode_multiscan_ov_part,
    multiscan_query_text,
    read_3dssg_materials,
    read_label_table,
    read_multiscan_ov_parts,
    read_ply_vertex_property,
    read_scannet200_gt,
    read_scannetpp_subset,
    vertex_materials,
)
from search3d_rec.eval.metrics import Prediction, evaluate_instances


def test_multiscan_ov_part_encoding_and_evaluation(tmp_path):
    assert decode_multiscan_ov_part(121003002) == (121, 3, 2)
    assert encode_multiscan_ov_part(11, 2, 1) == 11002001
    assert multiscan_query_text("trash_can", "door") == "trash can door"
    ids = np.zeros(300, dtype=np.int64)
    ids[:100] = encode_multiscan_ov_part(11, 2, 1)  # cabinet door #1
    ids[100:200] = encode_multiscan_ov_part(11, 2, 2)  # cabinet door #2
    path = tmp_path / "scene_00005_00_obj_part_inst.txt"
    np.savetxt(path, ids, fmt="%d")
    gt = read_multiscan_ov_parts(path, num_vertices=300)
    assert np.array_equal(gt, ids)
    mask = np.zeros(300, bool)
    mask[:100] = True
    result = evaluate_instances([(gt, [Prediction(mask, 11002, 0.9)])], [11002], min_region_size=10)
    assert result.ap50 == pytest.approx(0.5 * (1 + 1.0) / 2)  # one of two doors found, precision 1
    with pytest.raises(InputError, match="300 values but the mesh has 10"):
        read_multiscan_ov_parts(path, num_vertices=10)


def test_scannet200_gt_and_label_table(tmp_path):
    ids = np.array([0, 0, 3001, 3001, 5002, 5002], dtype=np.int64)  # label*1000 + inst + 1
    np.savetxt(tmp_path / "scene0011_00.txt", ids, fmt="%d")
    assert np.array_equal(read_scannet200_gt(tmp_path / "scene0011_00.txt"), ids)
    (tmp_path / "labels.json").write_text(json.dumps({"3": "cabinet", "5": "chair"}))
    (tmp_path / "labels.txt").write_text("# id name\n3 cabinet\n5 office chair\n")
    assert read_label_table(tmp_path / "labels.json") == {3: "cabinet", 5: "chair"}
    assert read_label_table(tmp_path / "labels.txt")[5] == "office chair"


def test_scannetpp_subset_one_file_per_query(tmp_path):
    scene = "25f3b7a318"
    annotation = f"{scene}_40bc2005-5121-489f-9f61-21795fce1e9e_e31b2f88-7d27-4ddf-92b5-ba7b3778be10"
    queries = {annotation: ["laptop", "keyboard"], "otherscene_a_b": ["chair", "seat"]}
    (tmp_path / "ov_part_query_dict.json").write_text(json.dumps(queries))
    ids = np.zeros(50, dtype=np.int64)
    ids[10:20] = 1001
    np.savetxt(tmp_path / f"{annotation}.txt", ids, fmt="%d")
    items = read_scannetpp_subset(tmp_path, tmp_path / "ov_part_query_dict.json", scene)
    assert len(items) == 1
    assert items[0]["object"] == "laptop" and items[0]["part"] == "keyboard"
    assert items[0]["query"] == "keyboard of the laptop"
    assert np.array_equal(items[0]["gt"], ids)
    with pytest.raises(InputError):
        read_scannetpp_subset(tmp_path, tmp_path / "ov_part_query_dict.json", "missing")


def _write_binary_ply(path, object_ids):
    n = len(object_ids)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property ushort objectId\nproperty uchar red\nelement face 0\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("objectId", "<u2"), ("red", "u1")])
    rows = np.zeros(n, dtype=dtype)
    rows["x"] = np.arange(n)
    rows["objectId"] = object_ids
    path.write_bytes(header.encode() + rows.tobytes())


def test_3rscan_materials_per_vertex(tmp_path):
    objects = {"scans": [{"scan": "abc", "objects": [
        {"id": "1", "label": "floor", "attributes": {"material": ["wooden"]}},
        {"id": "2", "label": "chair", "attributes": {"material": ["leather", "metal"]}},
        {"id": "3", "label": "plant", "attributes": {}},
    ]}]}
    (tmp_path / "objects.json").write_text(json.dumps(objects))
    ply = tmp_path / "labels.instances.annotated.v2.ply"
    _write_binary_ply(ply, [1, 1, 2, 3, 0])
    vertex_objects = read_ply_vertex_property(ply, "objectId").astype(np.int64)
    assert vertex_objects.tolist() == [1, 1, 2, 3, 0]
    materials = read_3dssg_materials(tmp_path / "objects.json", "abc")
    per_vertex = vertex_materials(vertex_objects, materials, ["wooden", "metal", "leather"])
    assert per_vertex.tolist() == [0, 0, 2, -1, -1]
    with pytest.raises(InputError, match="no vertex property"):
        read_ply_vertex_property(ply, "label")


def test_ascii_ply_property(tmp_path):
    ply = tmp_path / "a.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty int objectId\n"
                   "end_header\n0.5 7\n1.5 9\n")
    assert read_ply_vertex_property(ply, "objectId").tolist() == [7, 9]
