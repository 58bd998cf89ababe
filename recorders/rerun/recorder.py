"""RerunRecorder: the pipeline's events as Rerun entities on timelines (see `paths` for the layout).

Each event sets exactly its own timelines (the time context is reset first, because `set_time` is sticky),
so query results never carry a stale `frame` value. Class ids equal object/segment ids (65535 = none,
grey); colours come from a deterministic palette. Every mesh layer carries its geometry once, as static
data, and only its `class_ids` / `vertex_colors` on the timelines. Merges are replayed as per-step
annotation contexts (`replay`). Crops are one entity whose mosaic changes along the `object` timeline. The
query heatmap is one mesh whose colours change along `query`; query `n` clears `/queries/<n-1>`, so the
query view shows one answer at a time.
"""

from __future__ import annotations

import functools
import os
import subprocess
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from recorders.colors import colormap, palette, pca_rgb, per_vertex, rgba32
from recorders.rerun import paths as P
from recorders.rerun.blueprint import default_blueprint
from recorders.rerun.encoding import (
    crop_mosaic,
    encode_depth_png,
    encode_jpeg,
    id_boxes,
    same_mesh,
    vertex_normals,
)
from recorders.rerun.replay import NONE_ID, MergeReplay, class_ids, id_context
from recorders.rerun.sinks import Sinks
from recorders.rerun.tables import (
    crops_table,
    heatmap_legend,
    md,
    merge_text,
    object_name,
    ranking_table,
    vertex_scores,
    views_table,
)
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Frame, Mesh, Scan

MAX_HITS = 10
TOP_SCORES = 20


def _timed(fn: Callable) -> Callable:
    """Accumulate the wall time spent in a recorder method (the pipeline-side cost of recording)."""

    @functools.wraps(fn)
    def wrapper(self: RerunRecorder, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(self, *args, **kwargs)
        finally:
            cost = self.timings[fn.__name__]
            cost[0] += 1
            cost[1] += time.perf_counter() - t0

    return wrapper


class RerunRecorder:
    """Records every pipeline event to an .rrd file, a loopback live server and/or a spawned viewer."""

    def __init__(
        self,
        out: str | os.PathLike | None,
        *,
        serve: bool = False,
        spawn: bool = False,
        port: int = 9876,
        application_id: str = "search3d-rec",
        recording_id: str | None = None,
        frame_every: int = 1,
        jpeg_quality: int = 85,
        depth: str = "png",
        merge_every: int = 1,
    ) -> None:
        """`depth`: "png" (16-bit millimetres, lossless to 1 mm), "raw" (float32) or "none".

        `merge_every`: re-log the segment AnnotationContext on every k-th merge only (S entries each);
        the merge log line and the centroid lines are logged for every merge.
        """
        if depth not in ("png", "raw", "none"):
            raise ValueError(f"depth must be 'png', 'raw' or 'none', not {depth!r}")
        self.frame_every = max(1, int(frame_every))
        self.jpeg_quality = int(jpeg_quality)
        self.depth = depth
        self.merge_every = max(1, int(merge_every))
        self.timings: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
        self._closed = False
        self._frame_calls = 0
        self._frames_logged: dict[int, int] = {}  # frame index -> timestamp ns
        self._geometry: dict[str, Mesh] = {}  # entity path -> the mesh whose geometry is logged there
        self._normals: dict[int, tuple[Mesh, np.ndarray]] = {}
        self._scan_mesh: Mesh | None = None
        self._seg2d_ids = 0
        self._replay: MergeReplay | None = None
        self._replay_logged = 0  # merges applied in the last logged segment context
        self._last_merge_step: int | None = None
        self._merge_lines: list[np.ndarray] = []
        self._merge_objects: list[int] = []
        self._crop_boxes: dict[int, list[tuple]] = defaultdict(list)
        self._last_query: int | None = None
        self._stages: dict[int, tuple[str, float, dict]] = {}
        self._info: dict[str, Any] = {}

        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self.sinks = Sinks(self.rec, out, serve=serve, spawn=spawn, port=port, blueprint=default_blueprint())
        self.rec.log(P.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(P.QUERIES, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(P.CAMERA, rr.TransformAxes3D(0.15), static=True)

    # ------------------------------------------------------------------ sinks

    @property
    def out(self) -> Path | None:
        """The .rrd path (complete only after `close()`)."""
        return self.sinks.out

    @property
    def partial(self) -> Path | None:
        """The temporary name the file is written to until `close()`."""
        return self.sinks.partial

    @property
    def viewer(self) -> subprocess.Popen | None:
        """The spawned viewer process, if any."""
        return self.sinks.viewer

    @property
    def url(self) -> str | None:
        """The live server's address (loopback), when serving."""
        return self.sinks.url

    # ------------------------------------------------------------------ helpers

    def _at(self, **times: int) -> None:
        """Make exactly these timelines current (sensor_time in ns; the others are sequences)."""
        self.rec.reset_time()
        for name, value in times.items():
            if name == "sensor_time":
                self.rec.set_time(name, timestamp=np.datetime64(int(value), "ns"))
            else:
                self.rec.set_time(name, sequence=int(value))

    def _vertex_normals(self, mesh: Mesh) -> np.ndarray:
        cached = self._normals.get(id(mesh))
        if cached is None or cached[0] is not mesh:
            cached = self._normals[id(mesh)] = (mesh, vertex_normals(mesh))
        return cached[1]

    def _mesh3d(self, mesh: Mesh, **fields: Any) -> rr.Mesh3D:
        return rr.Mesh3D(
            vertex_positions=mesh.vertices,
            triangle_indices=mesh.faces,
            vertex_normals=self._vertex_normals(mesh),
            **fields,
        )

    def _static_geometry(self, path: str, mesh: Mesh) -> None:
        """Log a mesh's geometry once per entity (static); events then log only colours or class ids."""
        if self._geometry.get(path) is not mesh:
            self.rec.log(path, self._mesh3d(mesh), static=True)
            self._geometry[path] = mesh

    def _context(self, path: str, labels: list[str], colors: np.ndarray | None = None) -> None:
        """Static AnnotationContext: id i → labels[i] in a palette colour; NONE_ID → grey 'none'."""
        colors = palette(len(labels)) if colors is None else colors
        self.rec.log(path, id_context(labels, rgba32(colors)), static=True)

    # ------------------------------------------------------------------ input

    @_timed
    def on_scan(self, scan: Scan) -> None:
        """Input mesh, ground truth, camera trajectory and a short description (all static)."""
        self._info = {
            "scan": scan.name,
            "source": scan.source,
            "loader": scan.loader,
            "frames": len(scan),
            "resolution": scan.resolution,
            "poses": scan.pose_source,
        }
        self.rec.send_recording_name(scan.name or "search3d-rec")
        if scan.mesh is not None:
            self._scan_mesh = scan.mesh
            colors = {} if scan.mesh.colors is None else {"vertex_colors": rgba32(scan.mesh.colors)}
            self.rec.log(P.MESH, self._mesh3d(scan.mesh, **colors), static=True)
            self._geometry[P.MESH] = scan.mesh
            self._info["mesh vertices"] = scan.mesh.num_vertices
        if scan.mesh is not None and scan.gt is not None:
            self._log_ground_truth(scan)
        centres = [info.cam_to_world[:3, 3] for info in scan.infos if info.cam_to_world is not None]
        if len(centres) >= 2:
            strip = np.asarray(centres, dtype=np.float32)
            self.rec.log(P.TRAJECTORY, rr.LineStrips3D([strip], radii=0.005), static=True)
        doc = "\n".join(f"- **{k}**: {v}" for k, v in self._info.items())
        self.rec.log(P.INPUT, rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_ground_truth(self, scan: Scan) -> None:
        gt, mesh = scan.gt, scan.mesh
        for name, classes, labels in (
            ("objects", gt.object_class, gt.object_labels),
            ("parts", gt.part_class, gt.part_labels),
        ):
            path = f"{P.GT}/{name}"
            self._context(path, list(labels))
            self._static_geometry(path, mesh)
            self.rec.log(path, rr.Mesh3D.from_fields(class_ids=class_ids(classes)), static=True)
        self._info["ground truth"] = (
            f"{len(gt.object_labels)} object classes, {len(gt.part_labels)} part classes"
        )

    @_timed
    def on_frame(self, frame: Frame) -> None:
        """Camera pose, intrinsics, JPEG colour and depth on `frame`/`sensor_time` (every `frame_every`-th)."""
        self._frame_calls += 1
        if (self._frame_calls - 1) % self.frame_every == 0:
            self._log_frame(frame)

    def _log_frame(self, frame: Frame) -> None:
        self._at(frame=frame.index, sensor_time=frame.timestamp)
        T = frame.cam_to_world
        if T is not None:
            self.rec.log(P.CAMERA, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self.rec.log(
            P.IMAGE,
            rr.Pinhole(
                image_from_camera=frame.K,
                resolution=[frame.width, frame.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.3,
            ),
        )
        self.rec.log(P.RGB, encode_jpeg(frame.color, self.jpeg_quality))
        if self.depth == "png":
            self.rec.log(P.DEPTH, encode_depth_png(frame.depth))
        elif self.depth == "raw":
            self.rec.log(P.DEPTH, rr.DepthImage(frame.depth, meter=1.0))
        self._frames_logged[frame.index] = frame.timestamp

    # ------------------------------------------------------------------ stages 1-3

    @_timed
    def on_geometry(self, mesh: Mesh, source: str) -> None:
        """Stage 1: the mesh the method runs on; logged only when it is not the input mesh."""
        self._info["geometry"] = f"{source}, {mesh.num_vertices} vertices, {len(mesh.faces)} faces"
        if self._scan_mesh is not None and same_mesh(mesh, self._scan_mesh):
            return
        path = P.MESH if self._scan_mesh is None else P.GEOMETRY
        colors = {} if mesh.colors is None else {"vertex_colors": rgba32(mesh.colors)}
        self.rec.log(path, self._mesh3d(mesh, **colors), static=True)
        self._geometry[path] = mesh

    @_timed
    def on_objects(self, mesh: Mesh, object_ids: np.ndarray, labels: list[str] | None = None) -> None:
        """Stage 2: per-vertex object ids on one mesh entity, plus one Boxes3D entity for all objects."""
        object_ids = np.asarray(object_ids)
        m = int(object_ids.max()) + 1 if object_ids.size and object_ids.max() >= 0 else 0
        names = [object_name(k, labels) for k in range(m)]
        self._context(P.WORLD, names)
        self._at(stage=2)
        self._static_geometry(P.OBJECTS, mesh)
        self.rec.log(P.OBJECTS, rr.Mesh3D.from_fields(class_ids=class_ids(object_ids)))
        ids, mins, maxs = id_boxes(mesh.vertices, object_ids)
        if len(ids):
            self.rec.log(
                P.OBJECT_BOXES,
                rr.Boxes3D(
                    mins=mins,
                    sizes=maxs - mins,
                    class_ids=ids,
                    labels=[names[i] for i in ids],
                    radii=0.004,
                ),
            )

    @_timed
    def on_segments(self, mesh: Mesh, hierarchy: Hierarchy, name: str = "segments") -> None:
        """Stage 3: per-vertex segment ids at `/world/<name>` with a 'segment s · object o' context.

        The pre-merge "segments" are logged once (stage 3 and merge step -1); merges then only re-log the
        AnnotationContext. A later segmentation that coarsens them (e.g. "segments_merged") becomes a final
        context on `/world/segments` at stage 5 instead of a second mesh.
        """
        if name == "segments":
            self._replay = MergeReplay(hierarchy.segment_ids, hierarchy.segment_object)
            self._log_segment_base(mesh, stage=3, merge_step=-1)
            return
        if self._replay is not None and self._log_renumbered(hierarchy):
            return
        path = f"{P.WORLD}/{rr.escape_entity_path_part(name)}"
        labels = [f"segment {s} · object {int(o)}" for s, o in enumerate(hierarchy.segment_object)]
        self._context(path, labels)
        self._at(stage=5 if self._merge_lines else 3)
        self._static_geometry(path, mesh)
        self.rec.log(path, rr.Mesh3D.from_fields(class_ids=class_ids(hierarchy.segment_ids)))

    def _log_segment_base(self, mesh: Mesh, **times: int) -> None:
        """The pre-merge class ids (the only time they are logged) and the identity context."""
        self._at(**times)
        self._static_geometry(P.SEGMENTS, mesh)
        self.rec.log(P.SEGMENTS, rr.Mesh3D.from_fields(class_ids=self._replay.base), self._replay.context())
        self._replay_logged = self._replay.steps

    def _flush_replay(self) -> None:
        """Log the last merge state when `merge_every` skipped it."""
        if self._replay is not None and self._replay_logged != self._replay.steps:
            self._at(stage=5, merge_step=self._last_merge_step)
            self.rec.log(P.SEGMENTS, self._replay.context())
            self._replay_logged = self._replay.steps

    def _log_renumbered(self, hierarchy: Hierarchy) -> bool:
        """Final context 'segment new (was old ← …)' on `/world/segments` if `hierarchy` coarsens it."""
        old_to_new = self._replay.renumbering(hierarchy.segment_ids)
        if old_to_new is None:
            return False
        self._flush_replay()
        self._at(stage=5)
        self.rec.log(P.SEGMENTS, self._replay.context(old_to_new, hierarchy.segment_object))
        return True

    # ------------------------------------------------------------------ stage 4

    @_timed
    def on_views(
        self, frame_indices: np.ndarray, pixel_counts: np.ndarray, top_views: list[np.ndarray]
    ) -> None:
        """Stage 4: visible pixels (F_used, M) as a Tensor and a BarChart, and a top-views table."""
        counts = np.asarray(pixel_counts)
        frame_indices = np.asarray(frame_indices)
        self._at(stage=4)
        if counts.size:
            self.rec.log(P.VIEW_COUNTS, rr.Tensor(counts, dim_names=["frame", "object"]))
            self.rec.log(P.VIEW_VISIBLE, rr.BarChart(counts.sum(axis=0).astype(np.float64)))
        self.rec.log(P.VIEW_TABLE, rr.TextDocument(views_table(frame_indices, counts, top_views)))

    @_timed
    def on_object_crops(self, object_id: int, crops: list[np.ndarray], boxes: np.ndarray) -> None:
        """Stage 4: a mosaic of the object's crops on the `object` timeline; its boxes on their frames."""
        boxes = np.asarray(boxes).reshape(-1, 6)
        self._at(stage=4, object=object_id)
        if crops:
            mosaic = crop_mosaic(crops, boxes)
            self.rec.log(P.CROPS, encode_jpeg(mosaic, self.jpeg_quality))
        self.rec.log(P.CROPS_INFO, rr.TextDocument(crops_table(object_id, boxes)))
        touched = set()
        for f, level, *xyxy in boxes.tolist():
            self._crop_boxes[int(f)].append((int(object_id), int(level), xyxy))
            touched.add(int(f))
        for f in sorted(touched):
            self._log_crop_boxes(f)

    def _log_crop_boxes(self, frame_index: int) -> None:
        rows = self._crop_boxes[frame_index]
        times = {"frame": frame_index}
        if frame_index in self._frames_logged:
            times["sensor_time"] = self._frames_logged[frame_index]
        self._at(**times)
        self.rec.log(
            P.CROP_BOXES,
            rr.Boxes2D(
                array=np.array([r[2] for r in rows], dtype=np.float32),
                array_format=rr.Box2DFormat.XYXY,
                class_ids=[r[0] for r in rows],
                labels=[f"object {r[0]} · L{r[1]}" for r in rows],
            ),
        )

    @_timed
    def on_features(self, mesh: Mesh, hierarchy: Hierarchy, kind: str) -> None:
        """Stages 4/5: PCA-RGB of the object or segment features painted on the mesh."""
        if kind == "objects":
            feats, ids, stage = hierarchy.object_features, hierarchy.object_ids, 4
        elif kind == "segments":
            feats, ids, stage = hierarchy.segment_features, hierarchy.segment_ids, 5
        else:
            raise ValueError(f"kind must be 'objects' or 'segments', not {kind!r}")
        if feats is None:
            return
        path = f"{P.FEATURES}/{kind}"
        if kind == "segments":  # before merging on step -1, after it on the last merge step
            after = self._last_merge_step
            self._at(stage=stage, merge_step=-1 if after is None else after)
        else:
            self._at(stage=stage)
        self._static_geometry(path, mesh)
        colors = per_vertex(ids, pca_rgb(feats))
        self.rec.log(path, rr.Mesh3D.from_fields(vertex_colors=rgba32(colors)))

    # ------------------------------------------------------------------ stage 5

    @_timed
    def on_segments2d(self, frame: Frame, label_map: np.ndarray) -> None:
        """Stage 5: a sampled frame's 2D regions as a SegmentationImage over its RGB."""
        if frame.index not in self._frames_logged:
            self._log_frame(frame)
        label_map = np.asarray(label_map)
        top = int(label_map.max()) if label_map.size else 0
        if top >= self._seg2d_ids:
            self._seg2d_context(top)
        self._at(frame=frame.index, sensor_time=frame.timestamp, stage=5)
        ids = np.clip(label_map, 0, NONE_ID - 1).astype(np.uint16)
        self.rec.log(P.SEGMENTS_2D, rr.SegmentationImage(ids, opacity=0.5))

    def _seg2d_context(self, top: int) -> None:
        n = 256
        while n <= top:
            n *= 2
        colors = rgba32(palette(n))
        colors[0] = 0  # region 0 = none, transparent
        labels = ["none"] + [f"region {i}" for i in range(1, n)]
        self.rec.log(P.SEGMENTS_2D, id_context(labels, colors, none=False), static=True)
        self._seg2d_ids = n

    @_timed
    def on_merge(self, step: int, record: Any, mesh: Mesh, segment_ids: np.ndarray) -> None:
        """Stage 5: one merge → TextLog line, a remapping AnnotationContext, the centroid lines so far.

        The context maps every pre-merge segment id to the colour and label of the merged segment it now
        belongs to (every `merge_every`-th merge), so scrubbing `merge_step` recolours the mesh for
        S entries per step instead of N per-vertex ids.
        """
        self._at(stage=5, merge_step=step)
        if self._replay is None:  # no on_segments before merging: the first state seen is the base
            self._replay = MergeReplay(segment_ids, None)
            self._log_segment_base(mesh, stage=5, merge_step=step)
        else:
            self._replay.merge(int(record.a), int(record.b), int(record.object_id))
            if (self._replay.steps - 1) % self.merge_every == 0:
                self.rec.log(P.SEGMENTS, self._replay.context())
                self._replay_logged = self._replay.steps
        self._last_merge_step = int(step)
        self.rec.log(P.MERGE_LOG, rr.TextLog(merge_text(step, record)))
        self._merge_lines.append(np.stack([record.centroid_a, record.centroid_b]).astype(np.float32))
        self._merge_objects.append(int(record.object_id))
        self.rec.log(
            P.MERGE_LINES,
            rr.LineStrips3D(np.stack(self._merge_lines), class_ids=self._merge_objects, radii=0.006),
        )

    # ------------------------------------------------------------------ stage 6

    @_timed
    def on_query(self, index: int, result: Any, mesh: Mesh, hierarchy: Hierarchy) -> None:
        """Stage 6: heatmap, result boxes and vertices, ranking, scores and text at `/queries/<index>`."""
        self._at(stage=6, query=index)
        if self._last_query is not None and self._last_query != index:
            self.rec.log(P.query_path(self._last_query), rr.Clear(recursive=True))
        self._last_query = index
        base = P.query_path(index)
        scores = vertex_scores(result, hierarchy)
        self._static_geometry(P.HEATMAP, mesh)
        self.rec.log(P.HEATMAP, rr.Mesh3D.from_fields(vertex_colors=rgba32(colormap(scores))))
        self.rec.log(f"{base}/heatmap", rr.TextDocument(heatmap_legend(result, scores)))
        self._log_hits(base, result.hits[:MAX_HITS], mesh, hierarchy)
        self.rec.log(f"{base}/ranking", rr.TextDocument(ranking_table(result)))
        level = result.segment_scores if result.target == "segment" else result.object_scores
        if level is not None and len(level):
            top = np.sort(np.asarray(level, dtype=np.float64))[::-1][:TOP_SCORES]
            self.rec.log(f"{base}/scores", rr.BarChart(top))
        self.rec.log(f"{base}/text", rr.TextDocument(result.query, media_type=rr.MediaType.TEXT))

    def _log_hits(self, base: str, hits: list, mesh: Mesh, hierarchy: Hierarchy) -> None:
        mins, sizes, labels, colors, points, point_colors = [], [], [], [], [], []
        bright = palette(max(len(hits), 1))
        for rank, hit in enumerate(hits):
            ids = hierarchy.segment_ids if hit.kind == "segment" else hierarchy.object_ids
            verts = mesh.vertices[ids == hit.id]
            if not len(verts):
                continue
            lo, hi = verts.min(axis=0), verts.max(axis=0)
            mins.append(lo)
            sizes.append(hi - lo)
            labels.append(hit.label)
            colors.append(bright[rank])
            points.append(verts)
            point_colors.append(np.tile(bright[rank], (len(verts), 1)))
        if not mins:
            return
        self.rec.log(
            f"{base}/results",
            rr.Boxes3D(mins=mins, sizes=sizes, labels=labels, colors=colors, radii=0.008, show_labels=True),
        )
        self.rec.log(
            f"{base}/results_vertices",
            rr.Points3D(np.concatenate(points), colors=rgba32(np.concatenate(point_colors)), radii=0.008),
        )

    # ------------------------------------------------------------------ summary and close

    @_timed
    def on_stage(self, stage: int, name: str, seconds: float, counts: dict[str, Any]) -> None:
        """A stage finished: summary document and Scalars under `/pipeline/stats/` on `stage`."""
        self._stages[int(stage)] = (name, float(seconds), dict(counts))
        self._at(stage=stage)
        self.rec.log(f"{P.STATS}/stage_seconds", rr.Scalars(float(seconds)))
        for key, value in counts.items():
            if isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool):
                path = f"{P.STATS}/{rr.escape_entity_path_part(str(key))}"
                self.rec.log(path, rr.Scalars(float(value)))
        self.rec.log(P.SUMMARY, rr.TextDocument(self.summary()))

    def summary(self) -> str:
        """Markdown: stage timings and counts, then the recorder's own cost per event."""
        lines = ["# search3d-rec run", "", "| stage | name | seconds | counts |", "|---|---|---|---|"]
        for stage, (name, seconds, counts) in sorted(self._stages.items()):
            text = ", ".join(f"{k}={v}" for k, v in counts.items())
            lines.append(f"| {stage} | {md(name)} | {seconds:.2f} | {md(text)} |")
        lines += ["", "| recorder event | calls | ms total | ms/call |", "|---|---|---|---|"]
        for event, (calls, secs) in sorted(self.timings.items()):
            lines.append(f"| {event} | {int(calls)} | {secs * 1e3:.1f} | {secs * 1e3 / max(calls, 1):.2f} |")
        lines.append(f"\nframes logged: {len(self._frames_logged)} of {self._frame_calls} received")
        return "\n".join(lines)

    def close(self) -> None:
        """Final summary (static), flush, disconnect the sinks, then rename the file into place."""
        if self._closed:
            return
        self._closed = True
        self._flush_replay()
        self.rec.reset_time()
        self.rec.log(P.SUMMARY, rr.TextDocument(self.summary()), static=True)
        self.rec.flush()
        self.rec.disconnect()
        self.sinks.finish()

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
