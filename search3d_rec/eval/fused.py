"""The headline path's geometry for evaluation: a room's given mesh dropped, its frames TSDF-fused, and its
ground truth carried to the fused vertices (`eval.transfer`).

`fused_room(scan)` returns the scan with the fused mesh and transferred GT, so every benchmark table can be
computed on it unchanged. Fusion is the slow step (rendering every frame, integrating it); `cache_dir` keeps
fused meshes keyed by the scan's source, frame count, poses and voxel size, so repeated experiments on the
same rooms fuse once.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from search3d_rec.atomic import atomic_output
from search3d_rec.errors import InputError
from search3d_rec.eval.transfer import TRANSFER_DISTANCE, transfer_ground_truth
from search3d_rec.scan import Mesh, Scan

log = logging.getLogger("search3d_rec")

GEOMETRIES = ("given", "fused")


@dataclass
class FusedRoom:
    """A room on its fused mesh: the scan (fused mesh, transferred GT) and what fusion cost and kept."""

    scan: Scan
    seconds: float  # fusion wall time (0 when read from the cache)
    cached: bool
    labelled_fraction: float  # fused vertices within the transfer distance of a GT vertex


def _cache_key(scan: Scan, voxel: float, frame_step: int) -> str:
    poses = np.stack([np.asarray(i.cam_to_world, np.float64) for i in scan.infos])
    digest = hashlib.sha1()
    digest.update(f"{scan.source}|{len(scan)}|{voxel}|{frame_step}|{scan.pose_source}".encode())
    digest.update(np.round(poses, 6).tobytes())
    return digest.hexdigest()[:16]


def _load(path: Path) -> Mesh | None:
    try:
        with np.load(path) as data:
            return Mesh(data["vertices"], data["faces"], data["colors"])
    except (OSError, KeyError, ValueError):
        log.warning("ignoring unreadable fused-mesh cache %s", path)
        return None


def _save(path: Path, mesh: Mesh) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as f:
        np.savez(f, vertices=mesh.vertices, faces=mesh.faces, colors=mesh.colors)


def fused_room(
    scan: Scan,
    voxel: float = 0.02,
    frame_step: int = 1,
    transfer_distance: float = TRANSFER_DISTANCE,
    cache_dir: str | Path | None = None,
) -> FusedRoom:
    """`scan` with its given mesh replaced by a TSDF fusion of its frames and GT carried over."""
    from search3d_rec.geometry import fuse_tsdf

    if scan.mesh is None or scan.gt is None:
        raise InputError(f"{scan.source}: the fused benchmark needs a room with a mesh and ground truth")
    if not scan.has_poses:
        raise InputError(f"{scan.source}: some frames have no pose; estimate them with --poses kiss-icp")
    path = Path(cache_dir) / f"fused-{_cache_key(scan, voxel, frame_step)}.npz" if cache_dir else None
    mesh = _load(path) if path is not None and path.exists() else None
    cached, started = mesh is not None, time.perf_counter()
    if mesh is None:
        mesh = fuse_tsdf(scan.with_mesh(None), voxel_size=voxel, frame_step=frame_step)
        if path is not None:
            _save(path, mesh)
    seconds = 0.0 if cached else time.perf_counter() - started
    if mesh.num_vertices == 0:
        raise InputError(f"{scan.source}: fusion produced an empty mesh; check depth and poses")
    gt = transfer_ground_truth(scan.mesh.vertices, scan.gt, mesh.vertices, transfer_distance)
    out = scan.with_mesh(mesh)
    out.gt = gt
    out.metadata = {**scan.metadata, "geometry": "fused", "tsdf_voxel": voxel}
    labelled = float(np.mean(gt.object_class >= 0))
    return FusedRoom(out, seconds, cached, labelled)
