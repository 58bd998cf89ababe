"""The data model every loader produces: frames, meshes, ground truth and the lazily read `Scan`.

Conventions (see DESIGN.md): metres; depth float32 with 0 = invalid; `cam_to_world` 4×4 in the OpenCV
camera frame (x right, y down, z forward); K for the image as delivered; colour RGB uint8 at the depth's
resolution; timestamps integer nanoseconds.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from search3d_rec.errors import FrameReadError, InputError

log = logging.getLogger("search3d_rec")


@dataclass
class FrameInfo:
    """What is known about a frame without reading its pixels (cheap to hold for a long recording)."""

    index: int
    timestamp: int  # ns
    K: np.ndarray  # (3, 3) float64
    cam_to_world: np.ndarray | None  # (4, 4) float64; None when the source has no pose for it
    width: int
    height: int
    name: str = ""  # source-specific id (file name, message stamp, ...)


@dataclass
class Frame:
    """One posed RGB-D frame, pixels in memory."""

    index: int
    timestamp: int
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 = invalid
    K: np.ndarray  # (3, 3) float64
    cam_to_world: np.ndarray | None  # (4, 4) float64
    name: str = ""

    @property
    def width(self) -> int:
        return int(self.color.shape[1])

    @property
    def height(self) -> int:
        return int(self.color.shape[0])

    @property
    def world_to_cam(self) -> np.ndarray:
        if self.cam_to_world is None:
            raise ValueError(f"frame {self.index} has no pose")
        return np.linalg.inv(self.cam_to_world)


@dataclass
class Mesh:
    """A triangle mesh; vertex order is meaningful (ground truth and masks index into it)."""

    vertices: np.ndarray  # (N, 3) float32
    faces: np.ndarray  # (F, 3) int32
    colors: np.ndarray | None = None  # (N, 3) uint8 RGB

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32).reshape(-1, 3)
        if self.colors is not None:
            self.colors = np.ascontiguousarray(self.colors, dtype=np.uint8)

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def vertex_normals(self) -> np.ndarray:
        """(N, 3) float64 area-weighted unit vertex normals from the face winding (zero for vertices in no
        face). The one vertex-normal rule of the method; only `parts.py` keeps its own running-mean normals,
        on purpose, to stay bit-exact with ScanNet's segmentator."""
        v = self.vertices.astype(np.float64)
        f = self.faces
        face_normal = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n = np.zeros_like(v)
        for corner in range(3):
            for axis in range(3):
                n[:, axis] += np.bincount(f[:, corner], weights=face_normal[:, axis], minlength=len(v))
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


@dataclass
class GroundTruth:
    """Per-vertex annotations. Class arrays index into the label lists; -1 means none/unknown.

    `object_instance` is -1 on structure (floor, walls, ceiling), whose `object_class` still names it.
    `part_instance` ids are unique over the scene, and every part lies inside one object.
    """

    object_instance: np.ndarray  # (N,) int32
    part_instance: np.ndarray  # (N,) int32
    object_class: np.ndarray  # (N,) int32 -> object_labels
    part_class: np.ndarray  # (N,) int32 -> part_labels
    material: np.ndarray  # (N,) int32 -> material_labels
    color_name: np.ndarray  # (N,) int32 -> color_labels
    object_labels: list[str] = field(default_factory=list)
    part_labels: list[str] = field(default_factory=list)
    material_labels: list[str] = field(default_factory=list)
    color_labels: list[str] = field(default_factory=list)

    def object_class_of(self, instance: int) -> str:
        """Class name of one object instance."""
        idx = np.flatnonzero(self.object_instance == instance)
        return self.object_labels[int(self.object_class[idx[0]])]

    def part_name_of(self, part: int) -> tuple[str, str]:
        """(object class, part class) of one part instance."""
        idx = np.flatnonzero(self.part_instance == part)
        i = int(idx[0])
        return self.object_labels[int(self.object_class[i])], self.part_labels[int(self.part_class[i])]


PixelReader = Callable[[FrameInfo], tuple[np.ndarray, np.ndarray]]


class Scan:
    """A recording: frame metadata in memory, pixels read on demand by `read_pixels(info)`.

    `scan[i]` reads one frame; iterating reads them one at a time, so a long recording is never held in
    memory. A frame whose pixels cannot be read raises `FrameReadError` from `scan[i]`; `iter_frames`
    skips such frames, counts them in `skipped_frames` and logs one warning line.
    """

    def __init__(
        self,
        name: str,
        source: str,
        infos: Sequence[FrameInfo],
        read_pixels: PixelReader,
        *,
        mesh: Mesh | None = None,
        gt: GroundTruth | None = None,
        metadata: dict | None = None,
        loader: str = "",
        pose_source: str = "",
    ) -> None:
        self.name = name
        self.source = source
        self.infos = list(infos)
        self._read_pixels = read_pixels
        self.mesh = mesh
        self.gt = gt
        self.metadata = dict(metadata or {})
        self.loader = loader
        self.pose_source = pose_source
        self.skipped_frames: list[str] = []
        self._reported: set[str] = set()  # skip reasons already logged (shared with derived scans)

    def __len__(self) -> int:
        return len(self.infos)

    def __getitem__(self, i: int) -> Frame:
        info = self.infos[i]
        color, depth = self._read_pixels(info)
        if color.shape[:2] != depth.shape[:2]:
            raise FrameReadError(
                f"frame {info.name or info.index}: colour {color.shape[:2]} and depth {depth.shape[:2]} differ"
            )
        return Frame(
            index=info.index,
            timestamp=info.timestamp,
            color=np.ascontiguousarray(color, dtype=np.uint8),
            depth=np.ascontiguousarray(depth, dtype=np.float32),
            K=info.K,
            cam_to_world=info.cam_to_world,
            name=info.name,
        )

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(self, positions: Iterable[int] | None = None) -> Iterator[Frame]:
        """Frames at the given positions (default: all), skipping and counting unreadable ones."""
        skipped_before = len(self.skipped_frames)
        for i in range(len(self)) if positions is None else positions:
            try:
                yield self[i]
            except FrameReadError as err:
                self.skipped_frames.append(str(err))
        new = [r for r in self.skipped_frames[skipped_before:] if r not in self._reported]
        if new:  # each unreadable frame is reported once, however many passes read it
            self._reported.update(new)
            shown = "; ".join(new[:2]) + ("; ..." if len(new) > 2 else "")
            log.warning("skipped %d unreadable frame(s): %s", len(new), shown[:240])

    @property
    def has_poses(self) -> bool:
        return all(info.cam_to_world is not None for info in self.infos)

    @property
    def resolution(self) -> tuple[int, int] | None:
        """(width, height) of the first frame, or None for an empty scan."""
        if not self.infos:
            return None
        return self.infos[0].width, self.infos[0].height

    def with_infos(self, infos: Sequence[FrameInfo], pose_source: str | None = None) -> Scan:
        """The same recording with other frame metadata (e.g. estimated poses, a frame subset)."""
        scan = Scan(
            self.name,
            self.source,
            infos,
            self._read_pixels,
            mesh=self.mesh,
            gt=self.gt,
            metadata=self.metadata,
            loader=self.loader,
            pose_source=self.pose_source if pose_source is None else pose_source,
        )
        scan._reported = self._reported
        return scan

    def read_pixels(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        """(colour, depth) of one frame, straight from the source."""
        return self._read_pixels(info)

    def with_reader(self, read_pixels: PixelReader) -> Scan:
        """The same recording read through another pixel reader (e.g. one that also records frames)."""
        scan = self.with_infos(self.infos)
        scan._read_pixels = read_pixels
        return scan

    def with_frame_cache(self, positions: Iterable[int], max_bytes: int) -> Scan:
        """The same recording, keeping the pixels of the frames at `positions` once read, up to `max_bytes`.

        The feature steps read every sampled frame three or four times (visibility, crops, 2D segments,
        best views); a decoded or rendered frame costs far more than holding it. Frames are admitted until
        the budget is full and never evicted, so repeated passes in frame order keep hitting the first ones
        however long the recording. Cached arrays are read-only: a step that wrote into a frame would
        corrupt every later step's copy.
        """
        cache = _FrameCache({self.infos[int(p)].index for p in positions}, max_bytes, self._read_pixels)
        return self.with_reader(cache.read)

    def with_mesh(self, mesh: Mesh | None) -> Scan:
        scan = self.with_infos(self.infos)
        scan.mesh = mesh
        return scan


def scale_intrinsics(K: np.ndarray, src_wh: tuple[int, int], dst_wh: tuple[int, int]) -> np.ndarray:
    """K for an image resized from src (W, H) to dst (W, H), each axis by its own ratio.

    Simple form (fx·sx, cx·sx; fy·sy, cy·sy), used everywhere in this project. The reference code passes
    (H, W) to a (W, H) function; we do not copy that bug.
    """
    if min(src_wh) <= 0 or min(dst_wh) <= 0:
        raise InputError(
            f"camera intrinsics given for a {src_wh[0]}×{src_wh[1]} image, used at {dst_wh[0]}×{dst_wh[1]}: "
            "image sizes must be positive; check the intrinsics file's width and height"
        )
    sx = dst_wh[0] / src_wh[0]
    sy = dst_wh[1] / src_wh[1]
    out = np.array(K, dtype=np.float64, copy=True)
    out[0, 0] *= sx
    out[0, 2] *= sx
    out[1, 1] *= sy
    out[1, 2] *= sy
    return out


def is_valid_pose(T: np.ndarray | None) -> bool:
    """A finite 4×4 rigid transform: rotation, translation, last row 0 0 0 1 (ScanNet marks invalid poses
    with all -inf rows; a projective last row or huge entries are refused, not computed with)."""
    if T is None:
        return False
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=1e-6):
        return False
    R = T[:3, :3]
    if np.abs(R).max() > 1.0 + 1e-3 or np.abs(T[:3, 3]).max() > 1e6:  # rotation entries lie in [-1, 1];
        return False  # a translation beyond 1000 km is a broken file, and would overflow later products
    return bool(np.allclose(R @ R.T, np.eye(3), atol=1e-3) and abs(np.linalg.det(R) - 1.0) < 1e-3)


class _FrameCache:
    """(colour, depth) by frame index for an allowed set of frames, admitted until `max_bytes` is full."""

    def __init__(self, allowed: set[int], max_bytes: int, read_pixels: PixelReader) -> None:
        self.allowed = allowed
        self.free_bytes = int(max_bytes)
        self.read_pixels = read_pixels
        self.frames: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def read(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        hit = self.frames.get(info.index)
        if hit is not None:
            return hit
        color, depth = self.read_pixels(info)
        if info.index in self.allowed:
            color = np.ascontiguousarray(color, dtype=np.uint8)
            depth = np.ascontiguousarray(depth, dtype=np.float32)
            size = color.nbytes + depth.nbytes
            if size <= self.free_bytes:
                color.flags.writeable = depth.flags.writeable = False
                self.frames[info.index] = (color, depth)
                self.free_bytes -= size
        return color, depth
