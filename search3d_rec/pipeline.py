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

from search3d_rec import interrupts
from search3d_rec.arrays import normalize_rows
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.memory import release_free_heap
from search3d_rec.progress import Progress, timed
from search3d_rec.scan import Frame, Mesh, Scan

log = logging.getLogger("search3d_rec")

MIN_FRAME_SIDE = 8  # pixels: smaller frames hold no usable view (TSDF fusion and crops need more)


@dataclass
class PipelineConfig:
    """Every parameter of the method, with the paper's / official release's defaults."""

    encoder: str = "auto"
    objects: str = "geometric"  # geometric | masks:PATH | gt
    segments2d: str = "default"  # default | sam:CKPT
    segments2d_depth: str = "mesh"  # depth the 2D segmenter sees: mesh (rendered at the pose) | sensor
    segments2d_depth_stride: int = 2  # px between the rays that render the mesh's depth
    frame_step: int = 5  # every 5th frame is used for features
    max_frames: int | None = None
    frame_cache_mb: float = 128.0  # sampled frames kept in memory between the feature steps (0: re-read)
    device: str = "auto"
    tsdf_voxel: float = 0.02  # only when the input has no mesh
    tsdf_sdf_trunc: float | None = None  # metres; None: 4 voxels
    tsdf_depth_max: float = 5.0  # metres; farther depth is not fused
    # The geometric object backend (objects/geometric.py; `up` comes from the gravity estimate).
    geometric_plane_distance: float = 0.03  # metres from a structure plane that count as structure
    geometric_min_plane_extent: float = 1.0  # metres: smaller planes are furniture, not structure
    geometric_hidden_fraction: float = 0.2
    geometric_radius: float = 0.03  # metres: points closer than this join one component
    geometric_min_vertices: int = 200
    geometric_min_extent: float = 0.1  # metres
    geometric_max_gap: float = 0.3  # metres a floating piece may be from what it joins
    geometric_thin_width: float = 0.1  # metres: thinner pieces rejoin their furniture
    geometric_split_on_top: bool = True
    geometric_samples: int = 20000  # surface samples for the plane search
    geometric_seed: int = 0
    segment_k: float = 0.05  # Felzenszwalb threshold per object
    segment_min_vertices: int = 100
    cleanup_min_vertices: int = 30
    top_k_views: int = 5
    crop_levels: int = 3
    crop_ratio: float = 0.1
    object_depth_tol: float = 0.2  # metres, absolute
    segment_depth_rel_tol: float = 0.25  # relative to the sensor depth
    segment_border: int = 10  # px
    segment_crop_expand: float = 0.1  # a 2D region's crop grows by this fraction of its box per side
    merge: bool = True
    merge_distance: float = 0.07  # metres
    merge_feature_rule: str = "member_mean"  # how a merged segment's feature is formed (merging.py)
    merge_threshold: float | None = None  # None: the encoder's calibrated value (0.13 for SigLIP)
    search_mode: str = "avg"  # avg | max (ablation) | segment (segment cosine alone)
    level: str = "auto"  # auto | object | segment
    top: int = 10


@dataclass
class PipelineResult:
    """What `run_pipeline` returns: the posed scan, its mesh, the hierarchy, merges, answers, timings."""

    scan: Scan
    mesh: Mesh
    hierarchy: Hierarchy
    merges: list = field(default_factory=list)
    query_results: list = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    counts: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # caveats for the summary (honest answers)
    best_views: Any = None  # best_views.BestViews: the frame showing each object / segment best


DEMO_NOTE = (
    "the offline demo encoder knows only the procedural rooms' look; its scores on this input are not "
    "meaningful; use --encoder siglip with local weights"
)


def is_procedural(scan: Scan) -> bool:
    """True for a procedural room, opened directly or exported to a folder that says where it came from."""
    exported = (scan.metadata or {}).get("exported_from") or {}
    sources = (str(scan.loader or ""), str(scan.source or ""), str(exported.get("loader") or ""),
               str(exported.get("source") or ""))
    return any(s == "synthetic" or s.startswith("synthetic:") or s.startswith("synthetic?") for s in sources)


def honesty_notes(scan: Scan, encoder) -> list[str]:
    """Caveats a user must see with the answers (said once: an INFO line, the summary, the recording)."""
    if str(getattr(encoder, "name", "")).startswith("demo") and not is_procedural(scan):
        log.info("note: %s", DEMO_NOTE)
        return [DEMO_NOTE]
    return []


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
    """Drop frames without a valid pose or intrinsics (counted); the method needs posed, calibrated frames."""
    from search3d_rec.geometry import has_valid_intrinsics
    from search3d_rec.scan import is_valid_pose

    posed = [info for info in scan.infos if info.cam_to_world is not None]
    if not posed:
        raise InputError(
            f"{scan.source}: no frame has a camera pose; estimate poses with `--poses kiss-icp`"
        )
    rigid = [info for info in posed if is_valid_pose(info.cam_to_world)]
    if not rigid:
        raise InputError(f"{scan.source}: no camera pose is a rigid transform (rotation + translation, last row "
                         "0 0 0 1); check the pose files")
    calibrated = [info for info in rigid if has_valid_intrinsics(info.K)]
    if not calibrated:
        raise InputError(f"{scan.source}: the camera intrinsics are invalid (fx, fy must be > 0); check the "
                         "intrinsics file")
    sized = [info for info in calibrated if min(info.width, info.height) >= MIN_FRAME_SIDE]
    if not sized:
        raise InputError(f"{scan.source}: the frames are {calibrated[0].width}×{calibrated[0].height} pixels; "
                         f"the method needs frames of at least {MIN_FRAME_SIDE}×{MIN_FRAME_SIDE} pixels")
    if len(sized) == len(scan.infos):
        return scan
    log.warning("skipped %d frame(s): %d without a pose, %d with a non-rigid pose, %d with invalid intrinsics, "
                "%d smaller than %d×%d pixels", len(scan.infos) - len(sized), len(scan.infos) - len(posed),
                len(posed) - len(rigid), len(rigid) - len(calibrated), len(calibrated) - len(sized),
                MIN_FRAME_SIDE, MIN_FRAME_SIDE)
    return scan.with_infos(sized)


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


# ------------------------------------------------------------------------------------------ the steps
# One function per paper step; `run_pipeline` calls them in order, and the evaluation calls the same ones.


def merge_threshold(config: PipelineConfig, encoder) -> float:
    """The semantic-merging threshold: the config's when set, else the encoder's calibrated value."""
    return config.merge_threshold if config.merge_threshold is not None else float(encoder.merge_threshold)


def step_geometry(scan: Scan, config: PipelineConfig, progress: Progress | None = None) -> tuple[Mesh, str]:
    """① The scene mesh: the input's own, else TSDF fusion of the frames; (mesh, "given" | "tsdf")."""
    from search3d_rec import geometry

    if scan.mesh is not None:
        mesh, source = scan.mesh, "given"
    else:
        cb = (progress or Progress(enabled=False)).callback("1 TSDF fusion", len(scan))
        mesh, source = geometry.fuse_tsdf(
            scan, voxel_size=config.tsdf_voxel, sdf_trunc=config.tsdf_sdf_trunc, depth_max=config.tsdf_depth_max,
            progress=cb,
        ), "tsdf"
    if mesh.num_vertices == 0:
        raise InputError(f"{scan.source}: the scene mesh is empty; check the depth and poses (`search3d-rec inspect`)")
    return mesh, source


def step_objects(scan: Scan, mesh: Mesh, config: PipelineConfig, up: np.ndarray | None = None,
                 plane_search=None):
    """② Class-agnostic object proposals (at least one, else InputError). `up` (the estimated gravity
    direction, input frame) tells the geometric backend where the floor is; default +Z. `plane_search`
    (the gravity estimate's `search`) spares the backend a second plane search of the same mesh."""
    from search3d_rec import objects

    params = {}
    if config.objects == "geometric":
        params = geometric_params(config)
        if up is not None:
            params["up"] = tuple(float(v) for v in up)
        if plane_search is not None:
            params["plane_search"] = plane_search
    proposals = objects.propose_objects(mesh, config.objects, gt=scan.gt, scan=scan, **params)
    if not proposals.masks:
        raise InputError(f"{scan.source}: no object found in the scene (objects backend {config.objects!r})")
    return proposals


def geometric_params(config: PipelineConfig) -> dict[str, Any]:
    """The geometric backend's keyword arguments from the config's `geometric_*` fields."""
    prefix = "geometric_"
    return {f.name[len(prefix):]: getattr(config, f.name) for f in dataclasses.fields(config)
            if f.name.startswith(prefix)}


def step_segments(mesh: Mesh, proposals, config: PipelineConfig) -> Hierarchy:
    """③ Geometric segments per object: the hierarchy without features."""
    from search3d_rec.hierarchy import build_hierarchy

    return build_hierarchy(mesh, proposals, k=config.segment_k, min_vertices=config.segment_min_vertices,
                           cleanup_min=config.cleanup_min_vertices)


def sampled_positions(scan: Scan, config: PipelineConfig) -> np.ndarray:
    """Positions (into `scan.infos`) of the frames used for features: every `frame_step`-th."""
    from search3d_rec.object_features import views

    return views.sample_positions(len(scan), config.frame_step)


def step_object_features(scan: Scan, hierarchy: Hierarchy, positions: np.ndarray, encoder,
                         config: PipelineConfig, on_crops=None):
    """④ Top-K views per object → multi-level crops → mean embedding; sets `hierarchy.object_features`
    and returns the view selection."""
    from search3d_rec.object_features import encode, views

    selection = views.object_views(scan, hierarchy.object_ids, hierarchy.num_objects, positions,
                                   depth_tol=config.object_depth_tol, top_k=config.top_k_views)
    hierarchy.object_features = encode.object_features(scan, selection, encoder, levels=config.crop_levels,
                                                       ratio=config.crop_ratio, on_crops=on_crops)
    return selection


def step_segment_features(scan: Scan, mesh: Mesh, hierarchies: list[Hierarchy], positions: np.ndarray, encoder,
                          config: PipelineConfig, on_label_map=None) -> list[np.ndarray]:
    """⑤ Fused segment features of one or several segmentations of `mesh`, in one pass over the frames.

    Several hierarchies: vertices are grouped into cells of the common refinement (same segment in every
    hierarchy); a segment feature is a sum over its vertices, so the cells' sums added up per segment are
    exactly each hierarchy's sums.
    """
    from search3d_rec.segment_features import fusion, segments2d
    from search3d_rec.segment_features.segment_depth import SegmentDepth

    segmenter = segments2d.get_segmenter(config.segments2d)
    depth = SegmentDepth(mesh, config.segments2d_depth, config.segments2d_depth_stride)
    options = dict(rel_tol=config.segment_depth_rel_tol, border=config.segment_border,
                   expand=config.segment_crop_expand, on_label_map=on_label_map, segmenter_depth=depth)
    if len(hierarchies) == 1:
        return [fusion.segment_features(scan, mesh, hierarchies[0], positions, encoder, segmenter, **options)]
    ids = np.stack([np.asarray(h.segment_ids, dtype=np.int64) for h in hierarchies], axis=1)
    keep = np.flatnonzero((ids >= 0).any(axis=1))
    cells, cell_of = np.unique(ids[keep], axis=0, return_inverse=True)
    acc = fusion.fused_sums(scan, mesh.vertices[keep], cell_of.reshape(-1), len(cells), positions, encoder,
                            segmenter, **options)
    out = []
    for j, h in enumerate(hierarchies):
        owner = cells[:, j]
        sums = np.zeros((h.num_segments, acc.shape[1]))
        np.add.at(sums, owner[owner >= 0], acc[owner >= 0])
        out.append(normalize_rows(sums))
    return out


def step_merging(mesh: Mesh, hierarchy: Hierarchy, encoder, config: PipelineConfig, on_merge=None
                 ) -> tuple[Hierarchy, list]:
    """⑤b Semantic merging of neighbouring segments: (merged hierarchy, merge records)."""
    from search3d_rec.segment_features import merging

    return merging.merge_segments(mesh, hierarchy, threshold=merge_threshold(config, encoder),
                                  max_distance=config.merge_distance, feature_rule=config.merge_feature_rule,
                                  on_merge=on_merge)


# --------------------------------------------------------------------------------------- the sequence


def run_pipeline(
    scan: Scan,
    config: PipelineConfig | None = None,
    *,
    recorder=None,
    progress: Progress | None = None,
    queries: list[str] | None = None,
    encoder=None,
    scene_out: str | None = None,
) -> PipelineResult:
    """Build the hierarchy with features for `scan`, answer `queries`, optionally write the scene file.

    `config` defaults to `PipelineConfig()`; `encoder` to the config's; `recorder` (any object with the
    `search3d_rec.recorder.Recorder` methods) receives every intermediate.
    """
    from search3d_rec.gravity import estimate_up
    from search3d_rec.recorder import NullRecorder

    config = config or PipelineConfig()
    recorder = recorder or NullRecorder()
    progress = progress or Progress(enabled=False)
    queries = list(queries or [])
    encoder = encoder or prepare_encoder(config, queries)
    timings: dict[str, float] = {}
    counts: dict[str, Any] = {}

    scan = _posed(limit_frames(scan, config.max_frames))
    notes = honesty_notes(scan, encoder)
    recorder.on_scan(scan)
    for note in notes:
        recorder.on_note(note)
    scan = _teeing_scan(scan, recorder)
    counts["frames"] = len(scan)
    positions = sampled_positions(scan, config)
    scan = scan.with_frame_cache(positions, int(config.frame_cache_mb * 2**20))

    with timed(timings, "1 geometry"):
        mesh, source = step_geometry(scan, config, progress)
    counts["vertices"] = mesh.num_vertices
    interrupts.pause_point("pipeline")
    scan = scan.with_mesh(mesh)
    with timed(timings, "1 gravity"):  # the display's up and the object step's floor; frames stay as input
        gravity = estimate_up(mesh, [info.cam_to_world for info in scan.infos])
    counts["up"], counts["up_source"] = gravity.as_dict()["up"], gravity.source
    recorder.on_geometry(mesh, source, gravity=gravity)
    release_free_heap()  # see search3d_rec.memory: step boundaries are where little is live
    recorder.on_stage(1, "geometry", timings["1 geometry"], {"vertices": mesh.num_vertices, "source": source})

    with timed(timings, "2 objects"):
        proposals = step_objects(scan, mesh, config, up=gravity.up, plane_search=gravity.search)
    counts["objects"] = len(proposals.masks)

    with timed(timings, "3 segments"):
        hierarchy = step_segments(mesh, proposals, config)
    recorder.on_objects(mesh, hierarchy.object_ids)
    recorder.on_stage(2, "objects", timings["2 objects"], {"objects": hierarchy.num_objects})
    recorder.on_segments(mesh, hierarchy)
    counts["segments"] = hierarchy.num_segments
    release_free_heap()
    recorder.on_stage(3, "segments", timings["3 segments"], {"segments": hierarchy.num_segments})

    counts["sampled frames"] = len(positions)

    with timed(timings, "4 object features"):
        selection = step_object_features(scan, hierarchy, positions, encoder, config,
                                         on_crops=recorder.on_object_crops)
        frame_index = np.asarray([info.index for info in scan.infos], dtype=np.int64)
        recorder.on_views(frame_index[selection.positions], selection.pixel_counts,
                          [frame_index[v] for v in selection.top_views])
    recorder.on_features(mesh, hierarchy, "objects")
    seen = int(sum(len(v) > 0 for v in selection.top_views))
    counts["objects seen"] = seen
    if seen == 0:
        unread = scan.skipped_frames
        why = f"; {len(unread)} could not be read (first: {unread[0]})" if unread else ""
        raise InputError(f"{scan.source}: no object is visible in any of the {len(positions)} sampled frame(s)"
                         f"{why}; check the images, or sample more frames with a smaller --frame-step")
    release_free_heap()
    recorder.on_stage(4, "object features", timings["4 object features"], {"objects seen": seen})

    with timed(timings, "5 segment features"):
        hierarchy.segment_features = step_segment_features(scan, mesh, [hierarchy], positions, encoder, config,
                                                           on_label_map=recorder.on_segments2d)[0]
    release_free_heap()
    recorder.on_features(mesh, hierarchy, "segments")
    merges: list = []
    if config.merge:
        with timed(timings, "5b merging"):
            step = 0

            def on_merge(record, segment_ids):
                nonlocal step
                recorder.on_merge(step, record, mesh, segment_ids)
                step += 1

            hierarchy, merges = step_merging(mesh, hierarchy, encoder, config, on_merge=on_merge)
        counts["merges"] = len(merges)
        counts["segments after merging"] = hierarchy.num_segments
        recorder.on_segments(mesh, hierarchy, name="segments_merged")
        recorder.on_features(mesh, hierarchy, "segments")
    release_free_heap()
    recorder.on_stage(5, "segment features", timings["5 segment features"] + timings.get("5b merging", 0.0),
                      {"merges": len(merges), "segments": hierarchy.num_segments})

    hierarchy.params.update(_method_params(config, encoder))
    from search3d_rec.best_views import best_views

    with timed(timings, "5c best views"):
        best = best_views(scan, hierarchy, selection, depth_tol=config.object_depth_tol)

    # 6 scene file + search
    result = PipelineResult(scan, mesh, hierarchy, merges, [], timings, counts, notes, best)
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


# Settings that change only speed or memory, never a result: left out of the scene's method parameters
# and of the batch fingerprint, so changing them neither looks like another method nor redoes a batch.
RUNTIME_SETTINGS = frozenset({"frame_cache_mb"})


def method_settings(config: PipelineConfig) -> dict[str, Any]:
    """The config's fields that define the result (all but `RUNTIME_SETTINGS`)."""
    return {k: v for k, v in dataclasses.asdict(config).items() if k not in RUNTIME_SETTINGS}


def _method_params(config: PipelineConfig, encoder) -> dict:
    params = method_settings(config)
    params["encoder_name"] = encoder.name
    params["encoder_dim"] = encoder.dim
    params["merge_threshold_used"] = merge_threshold(config, encoder)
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
    from search3d_rec.retrieval import Searcher

    searcher = Searcher(hierarchy, encoder, mode=mode, top=top)
    results = searcher.search(queries, target=level)
    if recorder is not None and mesh is not None:
        for i, r in enumerate(results):
            recorder.on_query(i, r, mesh, hierarchy)
    return results
