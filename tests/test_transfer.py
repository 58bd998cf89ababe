"""Ground truth carried to a reconstructed mesh: nearest GT vertex within the transfer distance."""

from __future__ import annotations

import numpy as np

from search3d_rec.eval.transfer import TRANSFER_DISTANCE, transfer_ground_truth
from search3d_rec.scan import GroundTruth


def _gt(instance, part, cls) -> GroundTruth:
    n = len(instance)
    return GroundTruth(
        object_instance=np.array(instance, np.int32),
        part_instance=np.array(part, np.int32),
        object_class=np.array(cls, np.int32),
        part_class=np.array(part, np.int32),
        material=np.arange(n, dtype=np.int32),
        color_name=np.arange(n, dtype=np.int32),
        object_labels=["floor", "chair"],
        part_labels=["seat", "leg"],
        material_labels=["wood", "metal", "fabric"],
        color_labels=["red", "green", "blue"],
    )


def test_hand_built_transfer():
    # floor vertex at the origin, a chair's seat vertex 1 m above it, a leg vertex 10 cm beside the seat
    source = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])
    gt = _gt([-1, 0, 0], [-1, 0, 1], [0, 1, 1])
    target = np.array(
        [
            [0.0, 0.0, 0.03],  # 3 cm above the floor vertex: floor
            [0.04, 0.0, 1.0],  # nearer the seat (4 cm) than the leg (6 cm): seat
            [0.07, 0.0, 1.0],  # nearer the leg: leg
            [0.0, 0.0, 0.5],  # half a metre from everything: unlabelled
            [0.0, 0.0, 1.0 + TRANSFER_DISTANCE + 0.001],  # just beyond the distance: unlabelled
        ]
    )
    out = transfer_ground_truth(source, gt, target)
    assert out.object_instance.tolist() == [-1, 0, 0, -1, -1]
    assert out.object_class.tolist() == [0, 1, 1, -1, -1]
    assert out.part_instance.tolist() == [-1, 0, 1, -1, -1]
    assert out.material.tolist() == [0, 1, 2, -1, -1]
    assert out.object_labels == gt.object_labels and out.material_labels == gt.material_labels
    near = transfer_ground_truth(source, gt, target, max_distance=0.035)
    assert near.object_class.tolist() == [0, -1, 1, -1, -1]
    empty = transfer_ground_truth(source, gt, np.zeros((0, 3)))
    assert empty.object_instance.shape == (0,)
