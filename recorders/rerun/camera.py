"""The camera side of the recording: frames, 2D segments, crop boxes and mosaics, visible-pixel tables."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import rerun as rr

from recorders.colors import palette, rgba32
from recorders.rerun import paths as P
from recorders.rerun.encoding import crop_mosaic, encode_depth_png, encode_jpeg
from recorders.rerun.replay import NONE_ID, id_context
from recorders.rerun.tables import crops_table, markdown, views_table
from search3d_rec.scan import Frame


class CameraLogging:
    """Mixin of RerunRecorder: everything on the `frame` and `object` timelines (needs `rec` and `_at`)."""

    rec: rr.RecordingStream
    frame_every: int
    jpeg_quality: int
    depth: str

    def _init_camera(self) -> None:
        self._frame_calls = 0
        self._frames_logged: dict[int, int] = {}  # frame index -> timestamp ns
        self._seg2d_ids = 0
        self._crop_boxes: dict[int, list[tuple]] = defaultdict(list)

    def _at(self, **times: int) -> None:  # provided by the recorder
        raise NotImplementedError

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

    def _log_views(
        self, frame_indices: np.ndarray, pixel_counts: np.ndarray, top_views: list[np.ndarray]
    ) -> None:
        counts = np.asarray(pixel_counts)
        self._at(stage=4)
        if counts.size:
            self.rec.log(P.VIEW_COUNTS, rr.Tensor(counts, dim_names=["frame", "object"]))
            self.rec.log(P.VIEW_VISIBLE, rr.BarChart(counts.sum(axis=0).astype(np.float64)))
        self.rec.log(P.VIEW_TABLE, markdown(views_table(np.asarray(frame_indices), counts, top_views)))

    def _log_object_crops(self, object_id: int, crops: list[np.ndarray], boxes: np.ndarray) -> None:
        boxes = np.asarray(boxes).reshape(-1, 6)
        self._at(stage=4, object=object_id)
        if crops:
            self.rec.log(P.CROPS, encode_jpeg(crop_mosaic(crops, boxes), self.jpeg_quality))
        self.rec.log(P.CROPS_INFO, markdown(crops_table(object_id, boxes)))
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
        colors = palette(max(r[0] for r in rows) + 1)
        self.rec.log(
            P.CROP_BOXES,
            rr.Boxes2D(
                array=np.array([r[2] for r in rows], dtype=np.float32),
                array_format=rr.Box2DFormat.XYXY,
                class_ids=[r[0] for r in rows],
                colors=colors[[r[0] for r in rows]],
                labels=[f"object {r[0]} · L{r[1]}" for r in rows],
            ),
        )

    def _log_segments2d(self, frame: Frame, label_map: np.ndarray) -> None:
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
