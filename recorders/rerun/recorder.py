"""RerunRecorder: the pipeline's events as Rerun entities on timelines (layout and choices: `paths`).

Each event sets exactly its own timelines (the time context is reset first, because `set_time` is sticky).
The scene mesh is logged once, at `/world/scene`; objects, features, segments and heatmaps are colour
layers on it (`scene.layer`). Merges are replayed as per-vertex colours of the merge state every
`merge_every`-th step (and the last), while every step logs the merged pair (points, boxes), its centroid
line labelled with the merge's log line and the log line itself. The blueprint (`blueprint`) is sent once
the scene's gravity and bounds are known, so the 3D views open framed on the content.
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

from recorders.colors import palette, pca_rgb, per_vertex, rgba32
from recorders.rerun import paths as P
from recorders.rerun.blueprint import default_blueprint
from recorders.rerun.camera import CameraLogging
from recorders.rerun.encoding import same_mesh, vertex_normals
from recorders.rerun.merges import MergeLogging
from recorders.rerun.queries import log_query
from recorders.rerun.replay import MergeReplay
from recorders.rerun.scene import SceneFrame, boxes3d, id_colors, layer, scene_frame, sub_mesh
from recorders.rerun.sinks import Sinks
from recorders.rerun.tables import markdown, md, object_name
from search3d_rec.gravity import Gravity, estimate_up
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Frame, Mesh, Scan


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


class RerunRecorder(CameraLogging, MergeLogging):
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
        merge_every: int = 24,
        partial: str | os.PathLike | None = None,
        stdout: bool = False,
        connect: str | None = None,
    ) -> None:
        """`depth`: "png" (16-bit millimetres, lossless to 1 mm), "raw" (float32) or "none".

        `partial`: write the file there and leave renaming it to the caller (see `Sinks`); `connect`: also
        stream to the viewer or proxy at that `rerun+http://HOST:PORT/proxy` address.

        `merge_every`: log the per-vertex colours of the merge state on every k-th merge (and the last);
        the merged pair, its line and its log line are logged on every merge.
        """
        if depth not in ("png", "raw", "none"):
            raise ValueError(f"depth must be 'png', 'raw' or 'none', not {depth!r}")
        self.frame_every = max(1, int(frame_every))
        self.jpeg_quality = int(jpeg_quality)
        self.depth = depth
        self.merge_every = max(1, int(merge_every))
        self.timings: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
        self._init_camera()
        self._closed = False
        self._scan: Scan | None = None
        self._scene: Mesh | None = None  # the mesh whose geometry is at /world/scene
        self._frame: SceneFrame | None = None
        self._gravity: Gravity | None = None
        self._blueprint_sent = False
        self._object_names: list[str] = []
        self._init_merges()
        self._stages: dict[int, tuple[str, float, dict]] = {}
        self._info: dict[str, Any] = {}
        self._notes: list[str] = []

        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self.sinks = Sinks(
            self.rec, out, serve=serve, spawn=spawn, port=port, partial=partial, stdout=stdout, connect=connect
        )
        self.rec.log(P.ROOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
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

    @property
    def rotation(self) -> np.ndarray:
        """Input frame → gravity frame (identity until the scene is known)."""
        return np.eye(3) if self._frame is None else self._frame.rotation

    # ------------------------------------------------------------------ helpers

    def _at(self, **times: int) -> None:
        """Make exactly these timelines current (sensor_time in ns; the others are sequences)."""
        self.rec.reset_time()
        for name, value in times.items():
            if name == "sensor_time":
                self.rec.set_time(name, timestamp=np.datetime64(int(value), "ns"))
            else:
                self.rec.set_time(name, sequence=int(value))

    def _send_blueprint(self) -> None:
        if not self._blueprint_sent:
            frame = self._frame
            has_gt = self._scan is not None and self._scan.gt is not None and self._scene is self._scan.mesh
            self.rec.send_blueprint(default_blueprint(frame, ground_truth=has_gt), make_active=True)
            self._blueprint_sent = True

    def _ensure_scene(self, mesh: Mesh) -> None:
        """Log `mesh` as the shared scene geometry unless it is already there (static, once)."""
        if self._scene is not None and (self._scene is mesh or same_mesh(self._scene, mesh)):
            return
        self._scene = mesh
        if self._gravity is None:  # not given by the pipeline (e.g. a scene file): estimate it here
            cameras = [] if self._scan is None else [info.cam_to_world for info in self._scan.infos]
            self._gravity = estimate_up(mesh, cameras)
            self._info["up"] = f"{np.round(self._gravity.up, 4).tolist()} ({self._gravity.source})"
        centres = (
            []
            if self._scan is None
            else [i.cam_to_world[:3, 3] for i in self._scan.infos if i.cam_to_world is not None]
        )
        self._frame = scene_frame(mesh, self._gravity, np.asarray(centres).reshape(-1, 3))
        R = self._frame.rotation
        self.rec.log(P.WORLD, rr.Transform3D(mat3x3=R), static=True)  # input → gravity frame
        shown = ~self._frame.hidden_faces
        colors = {} if mesh.colors is None else {"vertex_colors": rgba32(mesh.colors)}
        geometry = rr.Mesh3D(
            vertex_positions=mesh.vertices,
            triangle_indices=mesh.faces[shown],
            vertex_normals=vertex_normals(mesh),
            **colors,
        )
        self.rec.log(P.SCENE, geometry, static=True)
        hidden = sub_mesh(mesh, self._frame.hidden_faces)
        if hidden is not None:
            extra = {} if hidden.colors is None else {"vertex_colors": rgba32(hidden.colors)}
            self.rec.log(
                P.STRUCTURE_HIDDEN,
                rr.Mesh3D(vertex_positions=hidden.vertices, triangle_indices=hidden.faces, **extra),
                static=True,
            )
        self._info["hidden structure faces"] = int(self._frame.hidden_faces.sum())
        if self._scan is not None and self._scan.gt is not None and mesh is self._scan.mesh:
            self._log_ground_truth(self._scan)
        self._send_blueprint()

    # ------------------------------------------------------------------ input and stage 1

    @_timed
    def on_scan(self, scan: Scan) -> None:
        """Camera trajectory and a short description (static); the mesh waits for `on_geometry`."""
        self._scan = scan
        self._info.update(
            scan=scan.name,
            source=scan.source,
            loader=scan.loader,
            frames=len(scan),
            resolution=scan.resolution,
            poses=scan.pose_source,
        )
        if scan.mesh is not None:
            self._info["mesh vertices"] = scan.mesh.num_vertices
        self.rec.send_recording_name(scan.name or "search3d-rec")
        centres = [info.cam_to_world[:3, 3] for info in scan.infos if info.cam_to_world is not None]
        if len(centres) >= 2:
            strip = np.asarray(centres, dtype=np.float32)
            self.rec.log(
                P.TRAJECTORY, rr.LineStrips3D([strip], radii=0.008, colors=[255, 210, 0]), static=True
            )
        self._log_input_doc()

    def _log_input_doc(self) -> None:
        doc = "\n".join(f"- **{k}**: {v}" for k, v in self._info.items())
        self.rec.log(P.INPUT, markdown(doc), static=True)

    def _log_ground_truth(self, scan: Scan) -> None:
        gt = scan.gt
        for name, classes in ((P.GT_OBJECTS_LAYER, gt.object_class), (P.GT_PARTS_LAYER, gt.part_class)):
            colors = id_colors(np.asarray(classes), None)
            self.rec.log(P.SCENE, layer(name, rgba32(colors)), static=True)
        self._info["ground truth"] = (
            f"{len(gt.object_labels)} object classes, {len(gt.part_labels)} part classes"
        )

    @_timed
    def on_frame(self, frame: Frame) -> None:
        """Camera pose, intrinsics, JPEG colour and depth on `frame`/`sensor_time` (every `frame_every`-th)."""
        self._frame_calls += 1
        if (self._frame_calls - 1) % self.frame_every == 0:
            self._log_frame(frame)

    @_timed
    def on_geometry(self, mesh: Mesh, source: str, gravity: Gravity | None = None) -> None:
        """Stage 1: the mesh the method runs on becomes `/world/scene`, rotated by `gravity` (up → +Z).

        A differing input mesh is kept as `/world/input_mesh`.
        """
        self._info["geometry"] = f"{source}, {mesh.num_vertices} vertices, {len(mesh.faces)} faces"
        if gravity is not None:
            self._gravity = gravity
            self._info["up"] = f"{np.round(gravity.up, 4).tolist()} ({gravity.source})"
        scan_mesh = self._scan.mesh if self._scan is not None else None
        if scan_mesh is not None and not same_mesh(scan_mesh, mesh):
            colors = {} if scan_mesh.colors is None else {"vertex_colors": rgba32(scan_mesh.colors)}
            self.rec.log(
                P.INPUT_MESH,
                rr.Mesh3D(vertex_positions=scan_mesh.vertices, triangle_indices=scan_mesh.faces, **colors),
                static=True,
            )
        self._ensure_scene(scan_mesh if scan_mesh is not None and same_mesh(scan_mesh, mesh) else mesh)
        self._log_input_doc()

    # ------------------------------------------------------------------ stages 2-4

    @_timed
    def on_objects(self, mesh: Mesh, object_ids: np.ndarray, labels: list[str] | None = None) -> None:
        """Stage 2: object colours (structure dimmed) as a static layer, and upright labelled boxes."""
        self._ensure_scene(mesh)
        object_ids = np.asarray(object_ids)
        m = int(object_ids.max()) + 1 if object_ids.size and object_ids.max() >= 0 else 0
        self._object_names = [object_name(k, labels) for k in range(m)]
        base = mesh.colors if mesh.colors is not None else None
        self.rec.log(P.SCENE, layer(P.OBJECTS_LAYER, rgba32(id_colors(object_ids, base, n=m))), static=True)
        ids = np.unique(object_ids[object_ids >= 0])
        if len(ids):
            _, boxes = boxes3d(
                mesh.vertices,
                object_ids,
                self.rotation,
                labels=[self._object_names[i] for i in ids],
                colors=palette(max(m, 1))[ids],
                radii=0.006,
                show_labels=True,
            )
            self.rec.log(P.OBJECT_BOXES, boxes, static=True)

    @_timed
    def on_segments(self, mesh: Mesh, hierarchy: Hierarchy, name: str = "segments") -> None:
        """Stage 3: segment colours on merge step −1 ("segments"); after merging ("segments_merged") the
        final segmentation in full colour one step past the last merge."""
        self._ensure_scene(mesh)
        if name == "segments" or self._replay is None:
            self._replay = MergeReplay(hierarchy.segment_ids, hierarchy.segment_object)
            self._at(stage=3, merge_step=-1)
            self._log_segment_colors(highlight=False)
            if name == "segments":
                return
        self._flush_replay()
        self._at(stage=5, merge_step=self._after_merging())
        colors = id_colors(np.asarray(hierarchy.segment_ids), None)
        self.rec.log(P.SCENE, layer(P.SEGMENTS_LAYER, rgba32(colors)))
        self.rec.log(P.MERGE_PAIR, rr.Clear(recursive=True))
        self.rec.log(P.MERGE_CURRENT, rr.Clear(recursive=False))

    @_timed
    def on_views(
        self, frame_indices: np.ndarray, pixel_counts: np.ndarray, top_views: list[np.ndarray]
    ) -> None:
        """Stage 4: visible pixels (F_used, M) as a Tensor and a BarChart, and a top-views table."""
        self._log_views(frame_indices, pixel_counts, top_views)

    @_timed
    def on_object_crops(self, object_id: int, crops: list[np.ndarray], boxes: np.ndarray) -> None:
        """Stage 4: a mosaic of the object's crops on the `object` timeline; its boxes on their frames."""
        self._log_object_crops(object_id, crops, boxes)

    @_timed
    def on_features(self, mesh: Mesh, hierarchy: Hierarchy, kind: str) -> None:
        """Stages 4/5: PCA-RGB of object (static) or segment features (merge step −1 / after merging)."""
        if kind == "objects":
            feats, ids = hierarchy.object_features, hierarchy.object_ids
        elif kind == "segments":
            feats, ids = hierarchy.segment_features, hierarchy.segment_ids
        else:
            raise ValueError(f"kind must be 'objects' or 'segments', not {kind!r}")
        if feats is None:
            return
        self._ensure_scene(mesh)
        colors = rgba32(per_vertex(ids, pca_rgb(feats)))
        if kind == "objects":
            self.rec.log(P.SCENE, layer(P.OBJECT_FEATURES_LAYER, colors), static=True)
            return
        after = self._last_merge_step is not None
        self._at(stage=5, merge_step=self._after_merging() if after else -1)
        self.rec.log(P.SCENE, layer(P.SEGMENT_FEATURES_LAYER, colors))

    # ------------------------------------------------------------------ stage 5

    @_timed
    def on_segments2d(self, frame: Frame, label_map: np.ndarray) -> None:
        """Stage 5: a sampled frame's 2D regions as a SegmentationImage over its RGB."""
        self._log_segments2d(frame, label_map)

    @_timed
    def on_merge(self, step: int, record: Any, mesh: Mesh, segment_ids: np.ndarray) -> None:
        """Stage 5: one merge → log line, the pair highlighted, its labelled line; state colours every k-th."""
        self._ensure_scene(mesh)
        self._log_merge(step, record, mesh, segment_ids)

    # ------------------------------------------------------------------ stage 6

    @_timed
    def on_query(self, index: int, result: Any, mesh: Mesh, hierarchy: Hierarchy) -> None:
        """Stage 6: heatmap layer, upright hit boxes and vertices, ranking, scores and text of query `index`."""
        self._ensure_scene(mesh)
        self._at(stage=6, query=index)
        log_query(self.rec, result, mesh, hierarchy, self.rotation)

    # ------------------------------------------------------------------ a saved scene

    def record_scene(self, mesh: Mesh, hierarchy: Hierarchy, source: str, notes: dict[str, Any] | None = None) -> None:
        """A scene file's content as a run records it: the mesh, objects, segments and both feature layers
        (query-ready: every colour layer of the run except the merge replay and the heatmaps)."""
        self._info.update(notes or {})
        self.on_geometry(mesh, source)
        self.on_objects(mesh, hierarchy.object_ids)
        self.on_segments(mesh, hierarchy)
        self.on_features(mesh, hierarchy, "objects")
        self.on_features(mesh, hierarchy, "segments")

    # ------------------------------------------------------------------ summary and close

    @_timed
    def on_stage(self, stage: int, name: str, seconds: float, counts: dict[str, Any]) -> None:
        """A stage finished: summary document and Scalars under `/pipeline/stats/` on `stage`."""
        self._stages[int(stage)] = (name, float(seconds), dict(counts))
        self._at(stage=stage)
        self.rec.log(f"{P.STATS}/stage_seconds", rr.Scalars(float(seconds)))
        for key, value in counts.items():
            if isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool):
                self.rec.log(f"{P.STATS}/{rr.escape_entity_path_part(str(key))}", rr.Scalars(float(value)))
        self.rec.log(P.SUMMARY, markdown(self.summary()))

    def on_note(self, text: str) -> None:
        """A caveat for the run summary (shown at its top)."""
        self._notes.append(str(text))

    def summary(self) -> str:
        """Markdown: caveats, stage timings and counts, then the recorder's own cost per event."""
        lines = ["# search3d-rec run", ""]
        lines += [f"> **Note:** {md(note)}" for note in self._notes] + ([""] if self._notes else [])
        lines += ["| stage | name | seconds | counts |", "|---|---|---|---|"]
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
        self._send_blueprint()
        self.rec.reset_time()
        self.rec.log(P.SUMMARY, markdown(self.summary()), static=True)
        self.rec.flush()
        self.rec.disconnect()
        self.sinks.finish()

    def __enter__(self) -> RerunRecorder:
        return self

    def abort(self) -> None:
        """Stop recording after a failure: disconnect the sinks and remove the temporary file."""
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.disconnect()
        finally:
            self.sinks.discard()

    def __exit__(self, exc_type, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
