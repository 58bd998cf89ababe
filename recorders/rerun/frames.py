"""Camera frames read back from a search3d-rec recording (`.rrd`): colour, depth, intrinsics and pose per
input frame index, as `run` logged them (`/world/camera`, `/world/camera/image`, `.../rgb`, `.../depth` on
the `frame` timeline; see `paths`). What a page needs to cut a hit's best view out of the recording.

Only the compressed images are held (a JPEG and a PNG per logged frame); a frame is decoded when asked for.
Rerun stores 3×3 matrices column-major.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from recorders.rerun import paths as P
from search3d_rec.errors import InputError


@dataclass
class RecordedFrame:
    """One camera frame: RGB uint8, depth in metres (or None), K (3×3) and cam_to_world (4×4)."""

    index: int
    color: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray
    cam_to_world: np.ndarray


def _column(batch, name: str) -> list | None:
    names = batch.schema.names
    return batch.column(names.index(name)).to_pylist() if name in names else None


def _mat3(flat) -> np.ndarray:
    return np.asarray(flat, np.float64).reshape(3, 3).T  # column-major → row-major


class RecordingFrames:
    """The frames of one `.rrd`, by input frame index (`frames()` lists those with colour, pose and K)."""

    def __init__(self, path: str | os.PathLike) -> None:
        from rerun.chunk import RrdReader

        self.path = str(path)
        if not os.path.isfile(self.path):
            raise InputError(f"recording {self.path} not found; pass the .rrd `run --out` wrote")
        self._rgb: dict[int, bytes] = {}
        self._depth: dict[int, bytes] = {}
        self._K: dict[int, np.ndarray] = {}
        self._pose: dict[int, np.ndarray] = {}
        try:
            chunks = list(RrdReader(self.path).stream())
        except Exception as err:  # noqa: BLE001 - the reader's own errors (not an .rrd, truncated)
            raise InputError(f"{self.path} is not a readable Rerun recording ({err})") from None
        for chunk in chunks:
            if chunk.is_static or chunk.entity_path not in (P.CAMERA, P.IMAGE, P.RGB, P.DEPTH):
                continue
            batch = chunk.to_record_batch()
            frames = _column(batch, P.FRAME)
            if frames is None:
                continue
            self._read(chunk.entity_path, batch, frames)

    def _read(self, entity: str, batch, frames: list) -> None:
        if entity == P.RGB or entity == P.DEPTH:
            blobs = _column(batch, "EncodedImage:blob" if entity == P.RGB else "EncodedDepthImage:blob")
            target = self._rgb if entity == P.RGB else self._depth
            for f, blob in zip(frames, blobs or [], strict=False):
                if f is not None and blob:
                    target[int(f)] = bytes(blob[0])
        elif entity == P.IMAGE:
            for f, K in zip(frames, _column(batch, "Pinhole:image_from_camera") or [], strict=False):
                if f is not None and K:
                    self._K[int(f)] = _mat3(K[0])
        else:
            mats = _column(batch, "Transform3D:mat3x3") or []
            trans = _column(batch, "Transform3D:translation") or []
            for f, R, t in zip(frames, mats, trans, strict=False):
                if f is not None and R and t:
                    T = np.eye(4)
                    T[:3, :3], T[:3, 3] = _mat3(R[0]), np.asarray(t[0], np.float64)
                    self._pose[int(f)] = T

    def frames(self) -> list[int]:
        return sorted(set(self._rgb) & set(self._K) & set(self._pose))

    def frame(self, index: int) -> RecordedFrame | None:
        """The decoded frame, or None when the recording did not log it (with colour, pose and K)."""
        index = int(index)
        if index not in self._rgb or index not in self._K or index not in self._pose:
            return None
        bgr = cv2.imdecode(np.frombuffer(self._rgb[index], np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            return None
        depth = None
        if index in self._depth:
            mm = cv2.imdecode(np.frombuffer(self._depth[index], np.uint8), cv2.IMREAD_UNCHANGED)
            if mm is not None and mm.shape[:2] == bgr.shape[:2]:
                depth = mm.astype(np.float32) / 1000.0
        return RecordedFrame(index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, self._K[index], self._pose[index])
