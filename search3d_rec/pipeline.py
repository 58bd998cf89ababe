"""Runs the Search3D steps in order, reports progress and emits every intermediate to a Recorder.

Steps (paper numbering): 1 geometry (given mesh or TSDF fusion), 2 class-agnostic objects, 3 geometric
segments per object, 4 object features (top-K views, multi-level crops), 5 segment features (2D segments,
pixel-aligned features, fusion) and semantic merging, 6 scene file and hierarchical search.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.progress import Progress, timed
from search3d_rec.scan import Frame, Mesh, Scan

log = logging.getLogger("search3d_rec")


@dataclass
class PipelineConfig:
    """Every parameter of the method, with the paper's / official release's defaults."""

    encoder: str = "auto"
    objects: str = "geometric"  # geometric | masks:PATH | gt
    segments2d: str = "default"  # default | sam:CKPT
    frame_step: int = 5  # every 5th frame is used for features
    max_frames: int | None = None
    device: str = "auto"
    tsdf_voxel: float = 0.02  # only when the input has no mesh
    segment_k: float = 0.05  # Felzenszwalb threshold per object
    segment_min_vertices: int = 100
    cleanup_min_vertices: int = 30
    top_k_views: int = 5
    crop_levels: int = 3
    crop_ratio: float = 0.1
    object_depth_tol: float = 0.2  # metres, absolute
    segment_depth_rel_tol: float = 0.25  # relative to the sensor depth
    segment_border: int = 10  # px
    merge: bool = True
    merge_distance: float = 0.07  # metres
    merge_threshold: float | None = None  # None: the encoder's calibrated value (0.13 for SigLIP)
    search_mode: str = "avg"  # avg | max (ablation) | segment (segment cosine alone)
    level: str = "auto"  # auto | object | segment
    top: int = 10


@dataclass
class PipelineResult:
    scan: Scan
    mesh: Mesh
    hierarchy: Hierarchy
    merges: list = field(default_factory=list)
    query_results: list = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    counts: dict[str, Any] = field(default_factory=dict)
    best_views: Any = None  # best_views.BestViews: the frame showing each object / segment best


def prepare_encoder(config: PipelineConfig, queries: list[str]):
    """Resolve the encoder and validate the queries before any heavy work (fail fast)."""
    from search3d_rec.encoders import get_encoder

    encoder = get_encoder(config.encoder, device=config.device)
    for query in queries:
        encoder.check_query(query)
    return encoder


def limit_frames(scan: Scan, max_frames: int | None) -> Scan:
    """The scan's first `max_frames` frames (all when None)."""
    if max_frames is None or max_frames >= len(scan):
        return scan
    return scan.with_infos(scan.infos[:max_frames])


def _posed(scan: Scan) -> Scan:
    """Drop frames without a pose (counted); the method needs posed frames."""
    posed = [info for info in scan.infos if info.cam_to_world is not None]
    if not posed:
        raise InputError(
            f"{scan.source}: no frame has a camera pose; estimate poses with `--poses kiss-icp`"
        )
    if len(posed) == len(scan.infos):
        return scan
    log.warning("skipped %d frame(s) without a pose", len(scan.infos) - len(posed))
    return scan.with_infos(posed)


def _teeing_scan(scan: Scan, recorder) -> Scan:
    """The same scan, whose frames are sent to the recorder the first time each is read."""
    logged: set[int] = set()
    read_pixels = scan.read_pixels

    def read(info):
        color, depth = read_pixels(info)
        if info.index not in logged:
            logged.add(info.index)
            recorder.on_frame(Frame(info.index, info.timestamp, color, depth, info.K, info.cam_to_world, info.name))
        return color, depth

    return scan.with_reader(read)


def run_pipeline(
    scan: Scan,
    config: PipelineConfig,
    *,
    recorder=None,
    progress: Progress | None = None,
    queries: list[str] | None = None,
    encoder=None,
    scene_out: str | None = None,
) -> PipelineResult:
    """Build the hierarchy with features for `scan`, answer `queries`, optionally write the scene file."""
    from search3d_rec import best_views, geometry, objects
    from search3d_rec.hierarchy import build_hierarchy
    from search3d_rec.object_features import encode, views
    from search3d_rec.recorder import NullRecorder
    from search3d_rec.segment_features import fusion, merging, segments2d

    recorder = recorder or NullRecorder()
    progress = progress or Progress(enabled=False)
    queries = list(queries or [])
    encoder = encoder or prepare_encoder(config, queries)
    timings: dict[str, float] = {}
    counts: dict[str, Any] = {}

    scan = _posed(limit_frames(scan, config.max_frames))
    recorder.on_scan(scan)
    scan = _teeing_scan(scan, recorder)
    counts["frames"] = len(scan)

    # 1 geometry
    with timed(timings, "1 geometry"):
        if scan.mesh is not None:
            mesh, source = scan.mesh, "given"
        else:
            cb = progress.callback("1 TSDF fusion", len(scan))
            mesh = geometry.fuse_tsdf(scan, voxel_size=config.tsdf_voxel, progress=cb)
            source = "tsdf"
        if mesh.num_vertices == 0:
            raise InputError(f"{scan.source}: the scene mesh is empty; check the depth and poses (`search3d-rec inspect`)")
    counts["vertices"] = mesh.num_vertices
    scan = scan.with_mesh(mesh)
    recorder.on_geometry(mesh, source)
    recorder.on_stage(1, "geometry", timings["1 geometry"], {"vertices": mesh.num_vertices, "source": source})

    # 2 objects
    with timed(timings, "2 objects"):
        proposals = objects.propose_objects(mesh, config.objects, gt=scan.gt)
    if not proposals.masks:
        raise InputError(f"{scan.source}: no object found in the scene (objects backend {config.objects!r})")
    counts["objects"] = len(proposals.masks)

    # 3 segments
    with timed(timings, "3 segments"):
        hierarchy = build_hierarchy(
            mesh,
            proposals,
            k=config.segment_k,
            min_vertices=config.segment_min_vertices,
            cleanup_min=config.cleanup_min_vertices,
        )
    recorder.on_objects(mesh, hierarchy.object_ids)
    recorder.on_stage(2, "objects", timings["2 objects"], {"objects": hierarchy.num_objects})
    recorder.on_segments(mesh, hierarchy)
    counts["segments"] = hierarchy.num_segments
    recorder.on_stage(3, "segments", timings["3 segments"], {"segments": hierarchy.num_segments})

    positions = views.sample_positions(len(scan), config.frame_step)
    counts["sampled frames"] = len(positions)

    # 4 object features
    with timed(timings, "4 object features"):
        views = views.object_views(
            scan,
            hierarchy.object_ids,
            hierarchy.num_objects,
            positions,
            depth_tol=config.object_depth_tol,
            top_k=config.top_k_views,
        )
        frame_index = np.asarray([info.index for info in scan.infos], dtype=np.int64)
        recorder.on_views(frame_index[views.positions], views.pixel_counts,
                          [frame_index[v] for v in views.top_views])
        hierarchy.object_features = encode.object_features(
            scan, views, encoder, levels=config.crop_levels, ratio=config.crop_ratio,
            on_crops=recorder.on_object_crops,
        )
    recorder.on_features(mesh, hierarchy, "objects")
    seen = int(sum(len(v) > 0 for v in views.top_views))
    counts["objects seen"] = seen
    recorder.on_stage(4, "object features", timings["4 object features"], {"objects seen": seen})

    # 5 segment features + semantic merging
    with timed(timings, "5 segment features"):
        segmenter = segments2d.get_segmenter(config.segments2d)
        hierarchy.segment_features = fusion.segment_features(
            scan, mesh, hierarchy, positions, encoder, segmenter,
            rel_tol=config.segment_depth_rel_tol, border=config.segment_border,
            on_label_map=recorder.on_segments2d,
        )
    recorder.on_features(mesh, hierarchy, "segments")
    merges: list = []
    if config.merge:
        threshold = config.merge_threshold if config.merge_threshold is not None else encoder.merge_threshold
        with timed(timings, "5b merging"):
            step = 0

            def on_merge(record, segment_ids):
                nonlocal step
                recorder.on_merge(step, record, mesh, segment_ids)
                step += 1

            hierarchy, merges = merging.merge_segments(
                mesh, hierarchy, threshold=threshold, max_distance=config.merge_distance, on_merge=on_merge
            )
        counts["merges"] = len(merges)
        counts["segments after merging"] = hierarchy.num_segments
        recorder.on_segments(mesh, hierarchy, name="segments_merged")
        recorder.on_features(mesh, hierarchy, "segments")
    recorder.on_stage(5, "segment features", timings["5 segment features"] + timings.get("5b merging", 0.0),
                      {"merges": len(merges), "segments": hierarchy.num_segments})

    hierarchy.params.update(_method_params(config, encoder))
    with timed(timings, "5c best views"):
        best = best_views.best_views(scan, hierarchy, views, depth_tol=config.object_depth_tol)

    # 6 scene file + search
    result = PipelineResult(scan, mesh, hierarchy, merges, [], timings, counts, best)
    if scene_out:
        with timed(timings, "6 scene file"):
            write_scene(result, scene_out, encoder)
    if queries:
        with timed(timings, "6 search"):
            result.query_results = answer_queries(
                hierarchy, encoder, queries, level=config.level, mode=config.search_mode, top=config.top,
                mesh=mesh, recorder=recorder,
            )
    recorder.on_stage(6, "search", timings.get("6 search", 0.0), {"queries": len(queries)})
    return result


def _method_params(config: PipelineConfig, encoder) -> dict:
    params = dataclasses.asdict(config)
    params["encoder_name"] = encoder.name
    params["encoder_dim"] = encoder.dim
    params["merge_threshold_used"] = (
        config.merge_threshold if config.merge_threshold is not None else encoder.merge_threshold
    )
    return params


def write_scene(result: PipelineResult, path: str, encoder, extra_provenance: dict | None = None) -> None:
    from search3d_rec import __version__
    from search3d_rec.scenefile import save_scene

    scan = result.scan
    provenance = {
        "input": scan.source,
        "loader": scan.loader,
        "scan": scan.name,
        "frames": len(scan),
        "pose_source": scan.pose_source,
        "tool_version": __version__,
        "created_unix": int(time.time()),
        **(extra_provenance or {}),
    }
    save_scene(path, result.mesh, result.hierarchy, encoder.name, encoder.dim,
               params=result.hierarchy.params, provenance=provenance, merges=result.merges, views=result.best_views)


def answer_queries(hierarchy: Hierarchy, encoder, queries: list[str], *, level: str = "auto",
                   mode: str = "avg", top: int = 10, mesh: Mesh | None = None, recorder=None) -> list:
    """Encode the queries and run the hierarchical search; each result is also sent to the recorder."""
    from search3d_rec.search import Searcher

    searcher = Searcher(hierarchy, encoder, mode=mode, top=top)
    results = searcher.search(queries, target=level)
    if recorder is not None and mesh is not None:
        for i, r in enumerate(results):
            recorder.on_query(i, r, mesh, hierarchy)
    return results
