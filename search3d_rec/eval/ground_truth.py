"""Ground-truth encodings of the synthetic benchmark: joint (object, part) class ids, per-vertex instance
values as the ScanNet-style evaluator expects them (``label * 1000 + k``), and the oracle hierarchy whose
segments are the GT parts."""

from __future__ import annotations

import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import GroundTruth, Mesh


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
    return Hierarchy(
        object_ids,
        segment_ids,
        owner[order].astype(np.int32),
        len(objects),
        params={"object_backend": "gt", "segments": "gt parts"},
    )
