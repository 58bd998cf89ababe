"""RerunRecorder: the pipeline's events as Rerun entities on timelines.

Timelines
---------
| timeline      | kind      | set by                                                        |
|---------------|-----------|---------------------------------------------------------------|
| `frame`       | sequence  | input frame index (frames, 2D segments, crop boxes)          |
| `sensor_time` | timestamp | the frame's timestamp (ns), next to `frame`                  |
| `stage`       | sequence  | pipeline step 1 geometry … 6 search                           |
| `merge_step`  | sequence  | one step per semantic merge (−1 = before merging)             |
| `query`       | sequence  | query index                                                   |
| `object`      | sequence  | object id, for flipping through the crop mosaics             |

Each event sets exactly its own timelines (the time context is reset first, because `set_time` is sticky),
so query results never carry a stale `frame` value.

Entities
--------
| entity                               | archetype                        | when                       |
|--------------------------------------|----------------------------------|----------------------------|
| `/world`                             | ViewCoordinates (Z up), AnnotationContext of objects | static |
| `/world/mesh`                        | Mesh3D, vertex colours           | static (on_scan / on_geometry) |
| `/world/geometry`                    | Mesh3D                           | static, only when the method's mesh differs from the input mesh |
| `/world/gt/objects`, `/world/gt/parts` | Mesh3D class_ids + AnnotationContext of GT class names | static |
| `/world/trajectory`                  | LineStrips3D of camera centres   | static                     |
| `/world/camera`                      | Transform3D (+ static TransformAxes3D) | frame                |
| `/world/camera/image`                | Pinhole (all fields each frame)  | frame                      |
| `/world/camera/image/rgb`            | EncodedImage (JPEG)              | frame                      |
| `/world/camera/image/depth`          | EncodedDepthImage (PNG, mm) or DepthImage | frame             |
| `/world/camera/image/segments_2d`    | SegmentationImage (+ own AnnotationContext) | frame, stage 5  |
| `/world/camera/image/crops`          | Boxes2D of the crops taken from this frame  | frame           |
| `/world/objects`                     | Mesh3D class_ids = object id     | stage 2                    |
| `/world/objects/boxes`               | Boxes3D (axis-aligned), labels   | stage 2                    |
| `/world/segments`                    | Mesh3D class_ids = pre-merge segment id, logged once | stage 3 + merge_step −1 |
| `/world/segments`                    | AnnotationContext: pre-merge id → merged segment's colour, label | stage 3 + merge_step −1; stage 5 + each merge_step (every `merge_every`-th, and the last); stage 5 alone: renumbered labels |
| `/world/segments_merged`             | Mesh3D class_ids + AnnotationContext | stage 5, only if the merged result does not coarsen `/world/segments` |
| `/world/merges`                      | LineStrips3D centroid a–b, all merges so far | stage 5, merge_step |
| `/world/features/objects`            | Mesh3D, PCA-RGB vertex colours   | stage 4                    |
| `/world/features/segments`           | Mesh3D, PCA-RGB vertex colours   | stage 5 + merge_step −1 (before merging) / last step (after) |
| `/pipeline/input`                    | TextDocument about the scan      | static                     |
| `/pipeline/views/counts`             | Tensor (F_used, M) visible pixels | stage 4                   |
| `/pipeline/views/visible`            | BarChart: visible pixels per object | stage 4                 |
| `/pipeline/views/table`              | TextDocument: each object's top views | stage 4               |
| `/pipeline/crops`                    | EncodedImage: one mosaic of ≤ 15 crops per object | stage 4, object |
| `/pipeline/crops/info`               | TextDocument: tile → frame, level, box | stage 4, object      |
| `/pipeline/merges`                   | TextLog, one line per merge      | stage 5, merge_step        |
| `/pipeline/summary`                  | TextDocument: stage timings, counts, recorder cost | stage; static at close |
| `/pipeline/stats/<name>`             | Scalars (stage seconds, numeric counts) | stage              |
| `/queries`                           | ViewCoordinates (Z up)           | static                     |
| `/queries/heatmap`                   | Mesh3D coloured by the current query's scores (viridis; unscored grey) | query |
| `/queries/<n>/heatmap`               | TextDocument: level and score range of the heatmap | query      |
| `/queries/<n>/results`               | Boxes3D of the top hits, `hit.label` | query                  |
| `/queries/<n>/results_vertices`      | Points3D of the top hits' vertices | query                    |
| `/queries/<n>/ranking`               | TextDocument (markdown table)    | query                      |
| `/queries/<n>/scores`                | BarChart of the top scores       | query                      |
| `/queries/<n>/text`                  | TextDocument: the query string   | query                      |

Choices: class ids equal object/segment ids (65535 = none, grey), colours come from a deterministic
palette. Every mesh layer carries its geometry once, as static data, and only its `class_ids` /
`vertex_colors` on the timelines (one layer per entity: geometry cannot be shared between entities, so it
is the bulk of the file). Merges are replayed without per-vertex data: `/world/segments` keeps the
pre-merge ids, and each merge step re-logs only its AnnotationContext (S entries), in which every
pre-merge id takes the colour of the segment it was merged into and a label such as
"segment 41 (← 44, 57) · object 3"; Rerun resolves class colours through that context, so scrubbing
`merge_step` recolours the mesh. The renumbered result after merging ("segments_merged") is one more
context on stage 5 ("segment 12 (was 41 ← 44, 57)"), not a second mesh. Contexts are built as Arrow arrays
directly (one Python `ClassDescription` per id would cost ~50 µs). Crops are one entity whose mosaic
changes along the `object` timeline (bounded entity count). The query heatmap is one mesh whose colours
change along `query`; query `n` clears `/queries/<n-1>`, so the query view shows one answer at a time.
The file is written to a temporary name next to `out` and renamed on `close()`.
"""

from __future__ import annotations

import functools
import os
import shutil
import socket
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import rerun as rr

from recorders.blueprint import default_blueprint
from recorders.colors import GREY, colormap, palette, pca_rgb, per_vertex, rgba32
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Frame, Mesh, Scan

NONE_ID = 65535  # class id of vertices without an object/segment
MAX_MOSAIC = 15
TILE = 96
MAX_HITS = 10
TOP_SCORES = 20
MAX_TABLE_ROWS = 300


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
        partial: str | os.PathLike | None = None,
    ) -> None:
        """`depth`: "png" (16-bit millimetres, lossless to 1 mm), "raw" (float32) or "none".

        `partial`: write to this temporary file and leave renaming it to the caller (who commits all of
        a command's outputs together); by default the recorder renames its own temporary file on close.

        `merge_every`: re-log the segment AnnotationContext on every k-th merge only (S entries each);
        the merge log line and the centroid lines are logged for every merge.
        """
        if out is None and not serve and not spawn:
            raise ValueError("RerunRecorder needs an output file, serve=True or spawn=True")
        if depth not in ("png", "raw", "none"):
            raise ValueError(f"depth must be 'png', 'raw' or 'none', not {depth!r}")
        self.out = Path(out) if out is not None else None
        self._rename = partial is None
        if partial is not None:
            self.partial = Path(partial)
        else:
            self.partial = self.out.with_name(f".{self.out.name}.{os.getpid()}.partial") if self.out else None
        self.frame_every = max(1, int(frame_every))
        self.jpeg_quality = int(jpeg_quality)
        self.depth = depth
        self.merge_every = max(1, int(merge_every))
        self.timings: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
        self.viewer: subprocess.Popen | None = None
        self.server: rr.GrpcServerSink | None = None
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
        self._notes: list[str] = []

        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self._connect(serve, spawn, port)
        self.rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("/queries", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("/world/camera", rr.TransformAxes3D(0.15), static=True)

    # ------------------------------------------------------------------ sinks

    def _connect(self, serve: bool, spawn: bool, port: int) -> None:
        """File sink (temporary name), loopback gRPC server, spawned loopback viewer; one blueprint."""
        sinks: list[Any] = []
        if self.partial is not None:
            self.partial.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.partial)))
        if serve:
            self.server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=port)
            sinks.append(self.server)
        if spawn:
            url = f"rerun+http://127.0.0.1:{port}/proxy"
            self.viewer = subprocess.Popen(viewer_command(port, connect=serve), start_new_session=True)
            if not serve:
                _wait_for_port(port)
                sinks.append(rr.GrpcSink(url))
        self.rec.set_sinks(*sinks, default_blueprint=default_blueprint())

    @property
    def url(self) -> str | None:
        """The live server's address (loopback), when serving."""
        return self.server.uri if self.server is not None else None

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
            self.rec.log("/world/mesh", self._mesh3d(scan.mesh, **colors), static=True)
            self._geometry["/world/mesh"] = scan.mesh
            self._info["mesh vertices"] = scan.mesh.num_vertices
        if scan.mesh is not None and scan.gt is not None:
            self._log_ground_truth(scan)
        centres = [info.cam_to_world[:3, 3] for info in scan.infos if info.cam_to_world is not None]
        if len(centres) >= 2:
            strip = np.asarray(centres, dtype=np.float32)
            self.rec.log("/world/trajectory", rr.LineStrips3D([strip], radii=0.005), static=True)
        doc = "\n".join(f"- **{k}**: {v}" for k, v in self._info.items())
        self.rec.log("/pipeline/input", rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_ground_truth(self, scan: Scan) -> None:
        gt, mesh = scan.gt, scan.mesh
        for name, classes, labels in (
            ("objects", gt.object_class, gt.object_labels),
            ("parts", gt.part_class, gt.part_labels),
        ):
            path = f"/world/gt/{name}"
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
            self.rec.log("/world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self.rec.log(
            "/world/camera/image",
            rr.Pinhole(
                image_from_camera=frame.K,
                resolution=[frame.width, frame.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.3,
            ),
        )
        self.rec.log("/world/camera/image/rgb", encode_jpeg(frame.color, self.jpeg_quality))
        if self.depth == "png":
            self.rec.log("/world/camera/image/depth", encode_depth_png(frame.depth))
        elif self.depth == "raw":
            self.rec.log("/world/camera/image/depth", rr.DepthImage(frame.depth, meter=1.0))
        self._frames_logged[frame.index] = frame.timestamp

    # ------------------------------------------------------------------ stages 1-3

    @_timed
    def on_geometry(self, mesh: Mesh, source: str) -> None:
        """Stage 1: the mesh the method runs on; logged only when it is not the input mesh."""
        self._info["geometry"] = f"{source}, {mesh.num_vertices} vertices, {len(mesh.faces)} faces"
        if self._scan_mesh is not None and _same_mesh(mesh, self._scan_mesh):
            return
        path = "/world/mesh" if self._scan_mesh is None else "/world/geometry"
        colors = {} if mesh.colors is None else {"vertex_colors": rgba32(mesh.colors)}
        self.rec.log(path, self._mesh3d(mesh, **colors), static=True)
        self._geometry[path] = mesh

    @_timed
    def on_objects(self, mesh: Mesh, object_ids: np.ndarray, labels: list[str] | None = None) -> None:
        """Stage 2: per-vertex object ids on one mesh entity, plus one Boxes3D entity for all objects."""
        object_ids = np.asarray(object_ids)
        m = int(object_ids.max()) + 1 if object_ids.size and object_ids.max() >= 0 else 0
        names = [_object_name(k, labels) for k in range(m)]
        self._context("/world", names)
        self._at(stage=2)
        self._static_geometry("/world/objects", mesh)
        self.rec.log("/world/objects", rr.Mesh3D.from_fields(class_ids=class_ids(object_ids)))
        ids, mins, maxs = id_boxes(mesh.vertices, object_ids)
        if len(ids):
            self.rec.log(
                "/world/objects/boxes",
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
        path = f"/world/{rr.escape_entity_path_part(name)}"
        labels = [f"segment {s} · object {int(o)}" for s, o in enumerate(hierarchy.segment_object)]
        self._context(path, labels)
        self._at(stage=5 if self._merge_lines else 3)
        self._static_geometry(path, mesh)
        self.rec.log(path, rr.Mesh3D.from_fields(class_ids=class_ids(hierarchy.segment_ids)))

    def _log_segment_base(self, mesh: Mesh, **times: int) -> None:
        """The pre-merge class ids (the only time they are logged) and the identity context."""
        self._at(**times)
        self._static_geometry("/world/segments", mesh)
        self.rec.log("/world/segments", rr.Mesh3D.from_fields(class_ids=self._replay.base), self._replay.context())
        self._replay_logged = self._replay.steps

    def _flush_replay(self) -> None:
        """Log the last merge state when `merge_every` skipped it."""
        if self._replay is not None and self._replay_logged != self._replay.steps:
            self._at(stage=5, merge_step=self._last_merge_step)
            self.rec.log("/world/segments", self._replay.context())
            self._replay_logged = self._replay.steps

    def _log_renumbered(self, hierarchy: Hierarchy) -> bool:
        """Final context 'segment new (was old ← …)' on `/world/segments` if `hierarchy` coarsens it."""
        old_to_new = self._replay.renumbering(hierarchy.segment_ids)
        if old_to_new is None:
            return False
        self._flush_replay()
        self._at(stage=5)
        self.rec.log("/world/segments", self._replay.context(old_to_new, hierarchy.segment_object))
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
            self.rec.log("/pipeline/views/counts", rr.Tensor(counts, dim_names=["frame", "object"]))
            self.rec.log("/pipeline/views/visible", rr.BarChart(counts.sum(axis=0).astype(np.float64)))
        self.rec.log("/pipeline/views/table", rr.TextDocument(views_table(frame_indices, counts, top_views)))

    @_timed
    def on_object_crops(self, object_id: int, crops: list[np.ndarray], boxes: np.ndarray) -> None:
        """Stage 4: a mosaic of the object's crops on the `object` timeline; its boxes on their frames."""
        boxes = np.asarray(boxes).reshape(-1, 6)
        self._at(stage=4, object=object_id)
        if crops:
            mosaic = crop_mosaic(crops, boxes)
            self.rec.log("/pipeline/crops", encode_jpeg(mosaic, self.jpeg_quality))
        self.rec.log("/pipeline/crops/info", rr.TextDocument(crops_table(object_id, boxes)))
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
            "/world/camera/image/crops",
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
        path = f"/world/features/{kind}"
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
        self.rec.log("/world/camera/image/segments_2d", rr.SegmentationImage(ids, opacity=0.5))

    def _seg2d_context(self, top: int) -> None:
        n = 256
        while n <= top:
            n *= 2
        colors = rgba32(palette(n))
        colors[0] = 0  # region 0 = none, transparent
        labels = ["none"] + [f"region {i}" for i in range(1, n)]
        self.rec.log("/world/camera/image/segments_2d", id_context(labels, colors, none=False), static=True)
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
                self.rec.log("/world/segments", self._replay.context())
                self._replay_logged = self._replay.steps
        self._last_merge_step = int(step)
        self.rec.log("/pipeline/merges", rr.TextLog(merge_text(step, record)))
        self._merge_lines.append(np.stack([record.centroid_a, record.centroid_b]).astype(np.float32))
        self._merge_objects.append(int(record.object_id))
        self.rec.log(
            "/world/merges",
            rr.LineStrips3D(np.stack(self._merge_lines), class_ids=self._merge_objects, radii=0.006),
        )

    # ------------------------------------------------------------------ stage 6

    @_timed
    def on_query(self, index: int, result: Any, mesh: Mesh, hierarchy: Hierarchy) -> None:
        """Stage 6: heatmap, result boxes and vertices, ranking, scores and text at `/queries/<index>`."""
        self._at(stage=6, query=index)
        if self._last_query is not None and self._last_query != index:
            self.rec.log(f"/queries/{self._last_query}", rr.Clear(recursive=True))
        self._last_query = index
        base = f"/queries/{index}"
        scores = vertex_scores(result, hierarchy)
        self._static_geometry("/queries/heatmap", mesh)
        self.rec.log("/queries/heatmap", rr.Mesh3D.from_fields(vertex_colors=rgba32(colormap(scores))))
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
        self.rec.log("/pipeline/stats/stage_seconds", rr.Scalars(float(seconds)))
        for key, value in counts.items():
            if isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool):
                path = f"/pipeline/stats/{rr.escape_entity_path_part(str(key))}"
                self.rec.log(path, rr.Scalars(float(value)))
        self.rec.log("/pipeline/summary", rr.TextDocument(self.summary()))

    def on_note(self, text: str) -> None:
        """A caveat for the run summary (logged once, shown at the top of /pipeline/summary)."""
        self._notes.append(str(text))

    def summary(self) -> str:
        """Markdown: caveats, stage timings and counts, then the recorder's own cost per event."""
        lines = ["# search3d-rec run", ""]
        lines += [f"> **Note:** {_md(note)}" for note in self._notes] + ([""] if self._notes else [])
        lines += ["| stage | name | seconds | counts |", "|---|---|---|---|"]
        for stage, (name, seconds, counts) in sorted(self._stages.items()):
            text = ", ".join(f"{k}={v}" for k, v in counts.items())
            lines.append(f"| {stage} | {_md(name)} | {seconds:.2f} | {_md(text)} |")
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
        self.rec.log("/pipeline/summary", rr.TextDocument(self.summary()), static=True)
        self.rec.flush()
        self.rec.disconnect()
        if self._rename and self.partial is not None and self.partial.exists():
            os.replace(self.partial, self.out)

    def abort(self) -> None:
        """Stop recording after a failure: disconnect the sinks and remove the temporary file."""
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.disconnect()
        finally:
            if self.partial is not None:
                self.partial.unlink(missing_ok=True)

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, exc_type, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# ---------------------------------------------------------------------- pure helpers


def viewer_command(port: int, *, connect: bool) -> list[str]:
    """Argv of a native viewer on loopback: listening on `port`, or connecting to our server there."""
    exe = Path(sys.executable).with_name("rerun")
    argv = [str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")]
    if connect:
        return argv + ["--connect", f"rerun+http://127.0.0.1:{port}/proxy"]
    return argv + ["--bind", "127.0.0.1", "--port", str(port)]


def _wait_for_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"no viewer listening on 127.0.0.1:{port} after {timeout:.0f} s")


_CONTEXT_TYPE = rr.components.AnnotationContextBatch._ARROW_DATATYPE


def id_context(
    labels: Sequence[str], colors: np.ndarray, ids: np.ndarray | None = None, *, none: bool = True
) -> rr.AnnotationContext:
    """AnnotationContext of ids (default 0..n-1) → labels and packed RGBA colours, built as one Arrow
    array (a Python ClassDescription per id costs ~50 µs); `none` adds NONE_ID → grey 'none'."""
    ids = np.arange(len(labels), dtype=np.uint16) if ids is None else np.asarray(ids, dtype=np.uint16)
    colors = np.asarray(colors, dtype=np.uint32)
    labels = list(labels)
    if none:
        ids = np.append(ids, np.uint16(NONE_ID))
        colors = np.append(colors, rgba32(GREY[None])[0])
        labels.append("none")
    entry = _CONTEXT_TYPE.value_type
    desc = entry.field("class_description").type
    info = pa.StructArray.from_arrays(
        [pa.array(ids, pa.uint16()), pa.array(labels, pa.string()), pa.array(colors, pa.uint32())],
        fields=list(desc.field("info").type),
    )
    n = len(ids)
    empty = pa.array(np.zeros(n + 1, np.int32))

    def no_keypoints(name: str) -> pa.Array:
        t = desc.field(name).type
        return pa.ListArray.from_arrays(empty, pa.array([], t.value_type), type=t)

    described = pa.StructArray.from_arrays(
        [info, no_keypoints("keypoint_annotations"), no_keypoints("keypoint_connections")],
        fields=list(desc),
    )
    entries = pa.StructArray.from_arrays([pa.array(ids, pa.uint16()), described], fields=list(entry))
    return rr.AnnotationContext(pa.ListArray.from_arrays(pa.array([0, n], pa.int32()), entries, type=_CONTEXT_TYPE))


class MergeReplay:
    """Which merged segment each pre-merge segment belongs to, as merges arrive (S-sized, no per-vertex work).

    `base` holds the per-vertex class ids (logged once); `context()` maps every original id to its current
    root's palette colour and a 'segment a (← b, c) · object o' label.
    """

    MAX_LISTED = 8

    def __init__(self, segment_ids: np.ndarray, segment_object: np.ndarray | None) -> None:
        ids = np.asarray(segment_ids)
        self.base = class_ids(ids)
        n = int(ids.max()) + 1 if ids.size and ids.max() >= 0 else 0
        if segment_object is not None:
            n = max(n, len(segment_object))
        self.root = np.arange(n)
        self.members: dict[int, list[int]] = {}  # root → its merged-in ids (only roots with merges)
        self.objects = np.full(n, -1, np.int64)
        if segment_object is not None:
            self.objects[: len(segment_object)] = np.asarray(segment_object)
        self.colors = rgba32(palette(n))
        self.labels = [self._label(s) for s in range(n)]
        self.steps = 0

    def _grow(self, n: int) -> None:
        old = len(self.root)
        if n <= old:
            return
        self.root = np.concatenate([self.root, np.arange(old, n)])
        self.objects = np.concatenate([self.objects, np.full(n - old, -1, np.int64)])
        self.colors = rgba32(palette(n))
        self.labels += [self._label(s) for s in range(old, n)]

    def _merged(self, r: int) -> str:
        """' ← b, c' for a root with merged-in segments, else ''."""
        merged = self.members.get(r)
        if not merged:
            return ""
        more = f", … +{len(merged) - self.MAX_LISTED}" if len(merged) > self.MAX_LISTED else ""
        return " ← " + ", ".join(map(str, merged[: self.MAX_LISTED])) + more

    def _label(self, r: int) -> str:
        merged = self._merged(r)
        text = f"segment {r}" + (f" ({merged[1:]})" if merged else "")
        return text + (f" · object {self.objects[r]}" if self.objects[r] >= 0 else "")

    def merge(self, a: int, b: int, object_id: int = -1) -> None:
        """Segment b (and all merged into it) joins a's merged segment."""
        self._grow(max(a, b) + 1)
        ra, rb = int(self.root[a]), int(self.root[b])
        self.steps += 1
        if ra == rb:
            return
        moved = [rb, *self.members.pop(rb, [])]
        self.members[ra] = sorted(self.members.get(ra, []) + moved)
        self.root[moved] = ra
        if self.objects[ra] < 0:
            self.objects[ra] = object_id
        label = self._label(ra)
        for s in [ra, *self.members[ra]]:
            self.labels[s] = label

    def context(
        self, old_to_new: np.ndarray | None = None, new_object: np.ndarray | None = None
    ) -> rr.AnnotationContext:
        """Original id → its root's colour and label; with `old_to_new`, 'segment new (was a ← b, c)'."""
        labels = self.labels
        if old_to_new is not None:
            names: dict[int, str] = {}
            labels = []
            for s, r in enumerate(self.root.tolist()):
                new = int(old_to_new[s])
                if new < 0:
                    labels.append(self.labels[s])
                    continue
                if r not in names:
                    obj = int(new_object[new]) if new_object is not None and new < len(new_object) else -1
                    names[r] = f"segment {new} (was {r}{self._merged(r)})" + (
                        f" · object {obj}" if obj >= 0 else ""
                    )
                labels.append(names[r])
        return id_context(labels, self.colors[self.root])

    def renumbering(self, segment_ids: np.ndarray) -> np.ndarray | None:
        """old id → new id when per-vertex `segment_ids` group vertices exactly like the current roots, else None.

        Ids without vertices map to -1.
        """
        new = np.asarray(segment_ids)
        if new.shape != self.base.shape:
            return None
        keep = self.base != NONE_ID
        if not np.array_equal(new < 0, ~keep):
            return None
        old = self.base[keep].astype(np.int64)
        new = new[keep].astype(np.int64)
        old_to_new = np.full(len(self.root), -1, np.int64)
        old_to_new[old] = new  # one of the values per old id; checked next
        if not np.array_equal(old_to_new[old], new):
            return None
        root_to_new = np.full(len(self.root), -1, np.int64)
        present = old_to_new >= 0
        root_to_new[self.root[present]] = old_to_new[present]
        if not np.array_equal(root_to_new[self.root[present]], old_to_new[present]):
            return None  # two vertices of one merged segment got different new ids
        if len(np.unique(old_to_new[present])) != len(np.unique(self.root[present])):
            return None  # two merged segments share a new id
        return old_to_new


def class_ids(ids: np.ndarray) -> np.ndarray:
    """Per-vertex ids (-1 = none) as Rerun class ids (uint16, NONE_ID = none)."""
    ids = np.asarray(ids)
    return np.where((ids < 0) | (ids >= NONE_ID), NONE_ID, ids).astype(np.uint16)


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """Area-weighted vertex normals (N, 3) float32 (zero for unreferenced vertices)."""
    v, f = mesh.vertices, mesh.faces
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    fn = np.stack(
        [
            e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
            e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
            e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0],
        ],
        axis=1,
    )
    n = np.zeros(v.shape, np.float64)
    for corner in range(3):
        for axis in range(3):
            n[:, axis] += np.bincount(f[:, corner], weights=fn[:, axis], minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(norm > 0, norm, 1.0)).astype(np.float32)


def id_boxes(vertices: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned boxes of the vertices of each id ≥ 0: (ids, mins, maxs)."""
    ids = np.asarray(ids)
    keep = np.flatnonzero(ids >= 0)
    if not len(keep):
        return np.zeros(0, int), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    order = keep[np.argsort(ids[keep], kind="stable")]
    uniq, starts = np.unique(ids[order], return_index=True)
    pts = vertices[order]
    return uniq, np.minimum.reduceat(pts, starts), np.maximum.reduceat(pts, starts)


def encode_jpeg(rgb: np.ndarray, quality: int) -> rr.EncodedImage:
    """RGB uint8 → JPEG EncodedImage (cv2 is faster here than `rr.Image(...).compress`)."""
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")


def encode_depth_png(depth: np.ndarray) -> rr.EncodedDepthImage:
    """Depth (m, float32) → 16-bit PNG in millimetres (0 stays invalid; clipped at 65.5 m)."""
    mm = np.clip(np.nan_to_num(depth) * 1000.0 + 0.5, 0, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", mm)
    if not ok:
        raise ValueError("PNG encoding failed")
    return rr.EncodedDepthImage(buf.tobytes(), media_type="image/png", meter=1000.0)


def crop_mosaic(crops: list[np.ndarray], boxes: np.ndarray) -> np.ndarray:
    """Up to MAX_MOSAIC crops letterboxed into TILE×TILE tiles, 5 per row, captioned 'f<frame> L<level>'."""
    crops = crops[:MAX_MOSAIC]
    cols = min(5, len(crops))
    rows = -(-len(crops) // cols)
    mosaic = np.zeros((rows * TILE, cols * TILE, 3), np.uint8)
    for i, crop in enumerate(crops):
        tile = _letterbox(np.asarray(crop, dtype=np.uint8))
        if i < len(boxes):
            caption = f"f{int(boxes[i, 0])} L{int(boxes[i, 1])}"
            cv2.putText(tile, caption, (2, TILE - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (255, 255, 0), 1)
        r, c = divmod(i, cols)
        mosaic[r * TILE : (r + 1) * TILE, c * TILE : (c + 1) * TILE] = tile
    return mosaic


def _letterbox(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    h, w = img.shape[:2]
    tile = np.zeros((TILE, TILE, 3), np.uint8)
    if h == 0 or w == 0:
        return tile
    s = TILE / max(h, w)
    nh, nw = max(1, round(h * s)), max(1, round(w * s))
    small = cv2.resize(img[..., :3], (nw, nh), interpolation=cv2.INTER_AREA)
    y, x = (TILE - nh) // 2, (TILE - nw) // 2
    tile[y : y + nh, x : x + nw] = small
    return tile


def vertex_scores(result: Any, hierarchy: Hierarchy) -> np.ndarray:
    """Per-vertex score of the query's target level (NaN where a vertex has no object/segment)."""
    if result.target == "segment" and result.segment_scores is not None:
        level, ids = np.asarray(result.segment_scores), hierarchy.segment_ids
    else:
        level, ids = np.asarray(result.object_scores), hierarchy.object_ids
    out = np.full(ids.shape[0], np.nan)
    ok = (ids >= 0) & (ids < len(level))
    out[ok] = level[ids[ok]]
    return out


def heatmap_legend(result: Any, scores: np.ndarray) -> str:
    """Markdown: what `/queries/heatmap` shows for this query (level and the viridis score range)."""
    finite = scores[np.isfinite(scores)]
    if not finite.size:
        return f"**{_md(result.query)}**: no scores (grey)"
    return (
        f"**{_md(result.query)}**: {result.target} scores on `/queries/heatmap`, viridis "
        f"{finite.min():.3f} (dark) → {finite.max():.3f} (yellow); grey = unscored"
    )


def merge_text(step: int, r: Any) -> str:
    """'merge 12: object 3 · seg 41 ← seg 44 · d=0.031 m · cos=0.27 · 180+95 verts'."""
    return (
        f"merge {step}: object {r.object_id} · seg {r.a} ← seg {r.b} · d={r.distance:.3f} m"
        f" · cos={r.cosine:.2f} · {r.size_a}+{r.size_b} verts"
    )


def ranking_table(result: Any) -> str:
    """Markdown: the query, then rank / kind / id / object / score / label of each hit."""
    lines = [
        f"### {_md(result.query)}",
        "",
        "| rank | kind | id | object | score | label |",
        "|---|---|---|---|---|---|",
    ]
    for h in result.hits:
        lines.append(f"| {h.rank} | {h.kind} | {h.id} | {h.object_id} | {h.score:.3f} | {_md(h.label)} |")
    return "\n".join(lines)


def views_table(frame_indices: np.ndarray, counts: np.ndarray, top_views: list[np.ndarray]) -> str:
    """Markdown: each object's visible pixels and its chosen views (frame: pixels)."""
    lines = ["| object | visible px | top views (frame: px) |", "|---|---|---|"]
    col = {int(f): i for i, f in enumerate(frame_indices)}
    for k, views in enumerate(top_views[:MAX_TABLE_ROWS]):
        total = int(counts[:, k].sum()) if counts.ndim == 2 and k < counts.shape[1] else 0
        parts = []
        for f in np.asarray(views).tolist():
            px = int(counts[col[f], k]) if f in col and k < counts.shape[1] else 0
            parts.append(f"{f}: {px}")
        lines.append(f"| {k} | {total} | {', '.join(parts)} |")
    if len(top_views) > MAX_TABLE_ROWS:
        lines.append(f"\n… {len(top_views) - MAX_TABLE_ROWS} more objects")
    return "\n".join(lines)


def crops_table(object_id: int, boxes: np.ndarray) -> str:
    """Markdown: the tiles of one object's mosaic."""
    lines = [
        f"### object {object_id}",
        "",
        "| tile | frame | level | x1 | y1 | x2 | y2 |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, (f, level, x1, y1, x2, y2) in enumerate(boxes[:MAX_MOSAIC].tolist()):
        lines.append(f"| {i} | {int(f)} | {int(level)} | {x1:.0f} | {y1:.0f} | {x2:.0f} | {y2:.0f} |")
    return "\n".join(lines)


def _object_name(k: int, labels: list[str] | None) -> str:
    if labels is not None and k < len(labels) and labels[k]:
        return f"object {k} · {labels[k]}"
    return f"object {k}"


def _md(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _same_mesh(a: Mesh, b: Mesh) -> bool:
    if a is b:
        return True
    return (
        a.vertices.shape == b.vertices.shape
        and a.faces.shape == b.faces.shape
        and (np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces))
    )
