"""Round-trip checks shared by the input-format tests: the same procedural room read directly and through
a file format must give the same objects (class-agnostic recall / precision against the room's ground
truth, on a TSDF-fused mesh) and the same camera centres."""

from __future__ import annotations

import numpy as np

ROOM = "synthetic:small?seed=2&frames=12&width=160&height=120"


def proposal_quality(scan, gt_scan, voxel: float = 0.03) -> tuple[float, float]:
    """(recall, precision) at IoU 0.5 of the geometric objects of `scan`'s fused mesh against the ground
    truth of `gt_scan` (carried onto the fused vertices by nearest GT vertex within 5 cm)."""
    from search3d_rec.eval.proposals import object_scores
    from search3d_rec.eval.transfer import transfer_ground_truth
    from search3d_rec.geometry import fuse_tsdf
    from search3d_rec.objects import propose_objects

    mesh = fuse_tsdf(scan, voxel_size=voxel)
    gt = transfer_ground_truth(gt_scan.mesh.vertices, gt_scan.gt, mesh.vertices)
    return object_scores(gt.object_instance, propose_objects(mesh, "geometric"))


def camera_centre_error(a, b) -> float:
    """Largest distance (m) between the camera centres of two scans' frames, paired in order."""
    assert len(a) == len(b), (len(a), len(b))
    return max(
        float(np.linalg.norm(x.cam_to_world[:3, 3] - y.cam_to_world[:3, 3])) for x, y in zip(a.infos, b.infos, strict=True)
    )
