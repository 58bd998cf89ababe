"""The best-view crop of a hit: its object's or segment's best view (stored in the scene file, format v2),
read from the run's recording (`--recording run.rrd`) or from the input the scene was built from (when it
can still be opened: a procedural room, or a path that still exists), with the hit's vertices projected into
it and the box around the visible ones cut out.

Visible = in front of the camera, inside the image and, where the frame has depth, within 5 cm (or 5 %) of
the depth seen there; when fewer than `MIN_VISIBLE` vertices pass the depth test every projected vertex
counts (a thin part the sensor missed still gets a box).
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

MIN_VISIBLE = 8
PAD = 0.12  # of the box's size, on each side
MIN_SIDE = 24  # px
MAX_SIDE = 200  # px of the returned JPEG's longer side
CACHE = 256  # crops kept


@dataclass
class ViewFrame:
    """What a crop needs of a frame: RGB, depth (m) or None, K and cam_to_world."""

    color: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray
    cam_to_world: np.ndarray


class FrameSource(Protocol):
    name: str

    def frame(self, index: int) -> ViewFrame | None: ...


class RecordingSource:
    """Frames of a `.rrd` written by `run` (the frames it logged: every sampled one)."""

    def __init__(self, path: str) -> None:
        from recorders.rerun.frames import RecordingFrames

        self.frames = RecordingFrames(path)
        self.name = f"recording {path}"

    def frame(self, index: int) -> ViewFrame | None:
        f = self.frames.frame(index)
        return None if f is None else ViewFrame(f.color, f.depth, f.K, f.cam_to_world)


class InputSource:
    """Frames of the scene's input, opened again through its loader (lazily, on the first crop)."""

    def __init__(self, uri: str, loader: str) -> None:
        self.uri, self.loader, self.name = uri, loader, f"input {uri}"
        self._scan = None
        self._positions: dict[int, int] = {}

    def _open(self):
        if self._scan is None:
            from loaders import open_scan

            self._scan = open_scan(self.uri, loader=self.loader or None)
            self._positions = {info.index: i for i, info in enumerate(self._scan.infos)}
        return self._scan

    def frame(self, index: int) -> ViewFrame | None:
        scan = self._open()
        pos = self._positions.get(int(index))
        if pos is None or scan.infos[pos].cam_to_world is None:
            return None
        f = scan[pos]
        return ViewFrame(f.color, f.depth, f.K, f.cam_to_world)


def input_source(provenance: dict) -> InputSource | None:
    """The scene's input when it can be opened as it was (not with estimated poses), else None."""
    import os

    uri, loader = str(provenance.get("input") or ""), str(provenance.get("loader") or "")
    if not uri or "kiss" in str(provenance.get("pose_source", "")).lower():
        return None
    if not (uri.startswith("synthetic") or os.path.exists(uri)):
        return None
    return InputSource(uri, loader)


class BestViewCrops:
    """JPEG crops of objects and segments from their best views; `None` when there is none to show."""

    def __init__(self, scene, source: FrameSource | None) -> None:
        self.scene = scene
        self.source = source
        self.views = getattr(scene, "views", None)
        self._cache: OrderedDict[tuple[str, int], bytes | None] = OrderedDict()
        self._lock = threading.Lock()
        self._failed = False

    @property
    def available(self) -> bool:
        return self.source is not None and self.views is not None and not self._failed

    def view_frame(self, kind: str, item: int) -> int:
        """The input frame index of the best view of object / segment `item` (-1: none)."""
        if self.views is None:
            return -1
        frames = self.views.object_frame if kind == "object" else self.views.segment_frame
        return int(frames[item]) if 0 <= item < len(frames) else -1

    def crop(self, kind: str, item: int) -> bytes | None:
        if kind not in ("object", "segment"):
            raise InputError(f"unknown kind {kind!r}; use object or segment")
        key = (kind, int(item))
        with self._lock:  # one frame decode at a time; the source may be a loader that is not thread-safe
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
            jpeg = self._make(kind, int(item)) if self.available else None
            self._cache[key] = jpeg
            while len(self._cache) > CACHE:
                self._cache.popitem(last=False)
            return jpeg

    def _make(self, kind: str, item: int) -> bytes | None:
        index = self.view_frame(kind, item)
        if index < 0:
            return None
        try:
            frame = self.source.frame(index)
        except Exception as err:  # noqa: BLE001 - a source that cannot be read means no crops, not a crash
            log.warning("best-view crops are off: %s could not be read (%s)", self.source.name, str(err)[:200])
            self._failed = True
            return None
        if frame is None:
            return None
        h = self.scene.hierarchy
        ids = h.object_ids if kind == "object" else h.segment_ids
        box = visible_box(self.scene.mesh.vertices[np.asarray(ids) == item], frame)
        if box is None:
            return None
        x0, y0, x1, y1 = box
        crop = frame.color[y0:y1, x0:x1]
        scale = MAX_SIDE / max(crop.shape[:2])
        if scale < 1:
            crop = cv2.resize(crop, (max(1, round(crop.shape[1] * scale)), max(1, round(crop.shape[0] * scale))),
                              interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        return buf.tobytes() if ok else None


def visible_box(points: np.ndarray, frame: ViewFrame) -> tuple[int, int, int, int] | None:
    """The padded pixel box (x0, y0, x1, y1) around the visible projections of `points`, or None."""
    if not len(points):
        return None
    H, W = frame.color.shape[:2]
    T = np.linalg.inv(frame.cam_to_world)
    cam = points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    front = cam[:, 2] > 1e-3
    cam = cam[front]
    if not len(cam):
        return None
    uv = cam @ frame.K.T
    u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    u, v, z = u[inside], v[inside], cam[inside, 2]
    if not len(u):
        return None
    if frame.depth is not None:
        d = frame.depth[v.astype(int), u.astype(int)]
        seen = (d > 0) & (np.abs(d - z) <= np.maximum(0.05, 0.05 * z))
        if seen.sum() >= MIN_VISIBLE:
            u, v = u[seen], v[seen]
    x0, x1, y0, y1 = u.min(), u.max(), v.min(), v.max()
    pad_x = max(PAD * (x1 - x0), (MIN_SIDE - (x1 - x0)) / 2, 0)
    pad_y = max(PAD * (y1 - y0), (MIN_SIDE - (y1 - y0)) / 2, 0)
    box = (int(max(0, x0 - pad_x)), int(max(0, y0 - pad_y)), int(min(W, x1 + pad_x + 1)), int(min(H, y1 + pad_y + 1)))
    return box if box[2] > box[0] and box[3] > box[1] else None
