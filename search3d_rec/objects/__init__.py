"""Class-agnostic object proposals (paper step 2): non-overlapping vertex masks from one of three backends.

* ``geometric`` (default, no weights): remove the structural planes that bound the scene (floor, walls,
  ceiling), split what is left into instances by connectivity (mesh edges plus a small radius), join
  floating pieces to their nearest neighbour below them and thin posts or panels (legs fusion cut off)
  to their nearest neighbour, and split objects standing on another's top surface. On fused Kinect-noisy
  rooms it beats ``views`` (see README).
* ``views``: 2D regions of sampled frames lifted to the mesh and merged by view consensus across frames
  (`objects.views`; needs the scan's posed frames).
* ``masks:PATH``: precomputed masks in the Mask3D / OpenMask3D / Search3D convention, a boolean
  (N_vertices, M) array in a ``.pt``, ``.npy`` or ``.npz`` file, optionally with scores.
* ``gt``: the scan's ground-truth object instances (oracle experiments, tests).

Every backend returns the same `ObjectProposals`: sorted vertex-index masks that do not overlap.
"""

from __future__ import annotations

from search3d_rec.errors import InputError
from search3d_rec.objects.geometric import geometric_objects
from search3d_rec.objects.masks import check_mask_file, gt_objects, load_mask_file
from search3d_rec.objects.proposals import ObjectProposals
from search3d_rec.scan import GroundTruth, Mesh, Scan

BACKENDS = "geometric | views | masks:PATH | gt"

__all__ = ["BACKENDS", "ObjectProposals", "check_backend", "propose_objects"]


def check_backend(backend: str, gt: GroundTruth | None = None, *, gt_known: bool = False) -> None:
    """Validate an objects backend before any work: a known name, a readable mask file, ground truth
    present for 'gt' (checked once the input is open: pass `gt_known=True` with its `gt`)."""
    if backend == "geometric":
        return
    if backend.startswith("masks:"):
        if not backend[len("masks:") :]:
            raise InputError(
                "masks needs a file: --objects masks:PATH (a .pt/.npy/.npz of (N_vertices, M) masks)"
            )
        check_mask_file(backend[len("masks:") :])
        return
    if backend == "gt":
        if gt_known and gt is None:
            raise InputError(
                "object backend 'gt' needs ground truth, and this scan has none; use 'geometric'"
            )
        return
    raise InputError(f"unknown --objects backend {backend!r}; choose one of: {BACKENDS}")


def propose_objects(
    mesh: Mesh, backend: str = "geometric", gt: GroundTruth | None = None, scan: Scan | None = None, **params
) -> ObjectProposals:
    """Class-agnostic object masks for `mesh` from the named backend (see module docstring); `scan`
    (posed frames) is what the ``views`` backend reads."""
    if backend == "geometric":
        return geometric_objects(mesh, **params)
    if backend == "views":
        from search3d_rec.objects.views import views_objects

        return views_objects(mesh, scan, **params)
    if backend.startswith("masks:"):
        return load_mask_file(backend[len("masks:") :], mesh.num_vertices, **params)
    if backend == "gt":
        if gt is None:
            raise InputError(
                "object backend 'gt' needs ground truth, and this scan has none; use 'geometric'"
            )
        return gt_objects(gt, mesh.num_vertices, **params)
    raise InputError(f"unknown object backend {backend!r}; choose one of: {BACKENDS}")
