"""A Rerun recording → `Scan` (loader "rrd"): a camera logged as a Pinhole (+ Transform3D on it or its
ancestors) with a colour Image / EncodedImage and a DepthImage / EncodedDepthImage below it, as Rerun's own
RGB-D and ARKit examples log them.

Choices: the camera is the Pinhole entity with both images below it (`camera=/world/camera` when there
are several), the timeline the one the images are on (`timeline=frame` when there are several). A frame
is a colour image; its depth is the depth image at the same time (`sync_tolerance` s for time
timelines); its pose is the composition of the latest Transform3D at or before that time of every
entity from the root down to the camera (static transforms hold at all times); its K the latest Pinhole.
The Pinhole's `camera_xyz` (RDF unless logged otherwise) is converted to the Scan's OpenCV camera (RDF);
depth is divided by the DepthImage's `meter`; colour is resized to depth's resolution (K scaled).
"""

from __future__ import annotations

import bisect
import logging
import threading
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from loaders.codec import imdecode
from loaders.rrd.index import COLOR_ARCHETYPES, DEPTH_ARCHETYPES, Row, RrdIndex, detect, index_for
from loaders.spec import LoaderSpec
from loaders.timesync import associate
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, scale_intrinsics

log = logging.getLogger("search3d_rec")

# Rerun's ViewDir codes → the direction in the OpenCV camera (x right, y down, z forward)
VIEW_DIRS = {1: (0, -1, 0), 2: (0, 1, 0), 3: (1, 0, 0), 4: (-1, 0, 0), 5: (0, 0, 1), 6: (0, 0, -1)}
VIEW_NAMES = {1: "U", 2: "D", 3: "R", 4: "L", 5: "F", 6: "B"}
CHANNEL_DTYPES = {6: np.uint8, 7: np.int8, 8: np.uint16, 9: np.int16, 10: np.uint32, 11: np.int32,
                  12: np.uint64, 13: np.int64, 33: np.float16, 34: np.float32, 35: np.float64}
COLOR_MODELS = {1: 1, 2: 3, 3: 4, 4: 3, 5: 4}  # ColorModel → channels (L, RGB, RGBA, BGR, BGRA)


# --- candidates ----------------------------------------------------------------------------------


def _below(entity: str, camera: str) -> bool:
    return entity == camera or entity.startswith(camera.rstrip("/") + "/")


@dataclass
class Candidate:
    camera: str
    color: tuple[str, str]  # (entity, archetype)
    depth: tuple[str, str]
    timelines: list[str]


def candidates(index: RrdIndex) -> list[Candidate]:
    """Every Pinhole entity with a colour and a depth image at or below it."""
    out = []
    for camera in index.entities("Pinhole"):
        colors = [(e, a) for a in COLOR_ARCHETYPES for e in index.entities(a) if _below(e, camera)]
        depths = [(e, a) for a in DEPTH_ARCHETYPES for e in index.entities(a) if _below(e, camera)]
        if not colors or not depths:
            continue
        color, depth = sorted(colors)[0], sorted(depths)[0]
        lines = sorted({t for r in index.get(*color) for t in r.times} & {t for r in index.get(*depth) for t in r.times})
        out.append(Candidate(camera, color, depth, lines))
    return out


def choose(index: RrdIndex, camera: str | None, timeline: str | None) -> tuple[Candidate, str]:
    found = candidates(index)
    if not found:
        pinholes = index.entities("Pinhole") or ["none"]
        images = index.entities("Image") + index.entities("EncodedImage") + index.entities("DepthImage")
        raise InputError(
            f"{index.path.name} has no camera to read: a Pinhole entity with a colour Image/EncodedImage and a "
            f"DepthImage below it (Pinhole entities: {', '.join(pinholes)}; image entities: "
            f"{', '.join(images) or 'none'})"
        )
    if camera:
        camera = "/" + camera.strip("/")
        chosen = next((c for c in found if c.camera == camera), None)
        if chosen is None:
            raise InputError(
                f"camera={camera} is not a camera of {index.path.name}; cameras: {', '.join(c.camera for c in found)}"
            )
    elif len(found) > 1:
        raise InputError(
            f"{index.path.name} has {len(found)} cameras ({', '.join(c.camera for c in found)}); name one with "
            f"--opt camera=ENTITY"
        )
    else:
        chosen = found[0]
    if not chosen.timelines:
        raise InputError(f"{chosen.camera}: its colour and depth images share no timeline (only static images?)")
    if timeline:
        if timeline not in chosen.timelines:
            raise InputError(
                f"timeline={timeline} is not a timeline of {chosen.camera}'s images; timelines: "
                f"{', '.join(chosen.timelines)}"
            )
    elif len(chosen.timelines) > 1:
        raise InputError(
            f"{chosen.camera}'s images are on {len(chosen.timelines)} timelines ({', '.join(chosen.timelines)}); "
            "name one with --opt timeline=NAME"
        )
    else:
        timeline = chosen.timelines[0]
    return chosen, timeline


# --- poses and calibrations ----------------------------------------------------------------------


class LatestAt:
    """Latest row at or before a time on one timeline (static rows hold at all times and win)."""

    def __init__(self, rows: list[Row], timeline: str) -> None:
        self.static = next((r for r in reversed(rows) if r.static), None)
        timed = sorted((r.times[timeline], k, r) for k, r in enumerate(rows) if timeline in r.times)
        self.times = [t for t, _, _ in timed]
        self.rows = [r for _, _, r in timed]

    def __bool__(self) -> bool:
        return self.static is not None or bool(self.rows)

    def at(self, t: int) -> Row | None:
        if self.static is not None:
            return self.static
        i = bisect.bisect_right(self.times, t) - 1
        return self.rows[i] if i >= 0 else None


def _set(value) -> bool:
    return value is not None and not (isinstance(value, list) and len(value) == 0)


def transform_matrix(values: dict) -> np.ndarray:
    """4×4 parent-from-child of one Transform3D row (translation, quaternion / axis-angle / mat3x3, scale)."""
    T = np.eye(4)
    R = np.eye(3)
    if _set(values.get("mat3x3")):
        R = np.asarray(values["mat3x3"], np.float64).reshape(3, 3).T  # column-major
    elif _set(values.get("quaternion")):
        R = Rotation.from_quat(np.asarray(values["quaternion"], np.float64)).as_matrix()
    elif _set(values.get("rotation_axis_angle")):
        aa = values["rotation_axis_angle"]
        axis = np.asarray(aa["axis"], np.float64)
        R = Rotation.from_rotvec(axis / max(np.linalg.norm(axis), 1e-12) * float(aa["angle"])).as_matrix()
    T[:3, :3] = R
    if _set(values.get("translation")):
        T[:3, 3] = np.asarray(values["translation"], np.float64)
    if _set(values.get("relation")) and int(values["relation"]) == 2:  # ChildFromParent
        T = np.linalg.inv(T)
    return T


def camera_axes(values: dict) -> tuple[np.ndarray, str]:
    """(A, name): A maps OpenCV camera coordinates to the Pinhole's `camera_xyz` axes (identity for RDF)."""
    codes = values.get("camera_xyz")
    if not _set(codes):
        return np.eye(3), "RDF"
    codes = [int(c) for c in codes]
    return np.array([VIEW_DIRS[c] for c in codes], np.float64), "".join(VIEW_NAMES[c] for c in codes)


def intrinsics(values: dict) -> tuple[np.ndarray, tuple[int, int] | None]:
    K = np.asarray(values["image_from_camera"], np.float64).reshape(3, 3).T  # column-major
    res = values.get("resolution")
    return K, (int(round(res[0])), int(round(res[1]))) if _set(res) else None


# --- pixels ---------------------------------------------------------------------------------------


def decode_color(archetype: str, batch, row: int) -> np.ndarray:
    if archetype == "EncodedImage":
        blob = _blob(batch.column("EncodedImage:blob"), row).tobytes()
        img, said = imdecode(blob, cv2.IMREAD_COLOR)
        if img is None:
            raise FrameReadError(f"cannot decode the encoded image ({said or 'not JPEG/PNG'})")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    fmt = batch.column("Image:format")[row].as_py()
    fmt = fmt[0] if isinstance(fmt, list) else fmt
    buf = _blob(batch.column("Image:buffer"), row)
    if fmt.get("pixel_format") is not None:
        raise FrameReadError(f"pixel format {fmt['pixel_format']} (YUV/Bayer) is not supported; log RGB images")
    dtype = CHANNEL_DTYPES.get(fmt.get("channel_datatype") or 6, np.uint8)
    channels = COLOR_MODELS.get(fmt.get("color_model") or 2, 3)
    img = np.frombuffer(buf.tobytes(), dtype).reshape(fmt["height"], fmt["width"], channels)
    if dtype != np.uint8:
        img = np.clip(img.astype(np.float64) * (255.0 if np.issubdtype(dtype, np.floating) else 1), 0, 255).astype(np.uint8)
    model = fmt.get("color_model") or 2
    if model == 1:
        return cv2.cvtColor(img[..., 0], cv2.COLOR_GRAY2RGB)
    if model in (4, 5):
        img = img[..., [2, 1, 0]]
    return np.ascontiguousarray(img[..., :3])


def _blob(column, row: int) -> np.ndarray:
    """The bytes of one row's (single) blob: list<list<uint8>> cells flattened, slices respected."""
    import pyarrow as pa

    arr = column.slice(row, 1)
    while pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        arr = arr.flatten()
    return arr.to_numpy(zero_copy_only=False)


def decode_depth(archetype: str, batch, row: int, meter: float) -> np.ndarray:
    if archetype == "EncodedDepthImage":
        blob = _blob(batch.column("EncodedDepthImage:blob"), row).tobytes()
        raw, said = imdecode(blob, cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise FrameReadError(f"cannot decode the encoded depth image ({said or 'not PNG'})")
    else:
        fmt = batch.column("DepthImage:format")[row].as_py()
        fmt = fmt[0] if isinstance(fmt, list) else fmt
        buf = _blob(batch.column("DepthImage:buffer"), row)
        dtype = CHANNEL_DTYPES.get(fmt.get("channel_datatype") or 8, np.uint16)
        raw = np.frombuffer(buf.tobytes(), dtype).reshape(fmt["height"], fmt["width"])
    depth = raw.astype(np.float32) / np.float32(meter)
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth


@dataclass
class FramePlan:
    color: Row
    depth: Row
    meter: float


class RrdPixels:
    """`read_pixels(info)`: the frame's two image rows, read by a forward cursor over the chunk stream
    (frames read in order cost one pass; going back restarts the stream). Picklable."""

    def __init__(self, path: Path, color_arch: str, depth_arch: str, frames: dict[int, FramePlan], size):
        self.path, self.color_arch, self.depth_arch = path, color_arch, depth_arch
        self.frames, self.size = frames, size
        self._reset()

    def _reset(self) -> None:
        self._stream = None
        self._position = -1
        self._cache: dict[int, object] = {}
        self._needed: set[int] | None = None
        self._cache_bytes = 0
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:
        return {k: getattr(self, k) for k in ("path", "color_arch", "depth_arch", "frames", "size")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._reset()

    CACHE_BYTES = 256 << 20  # decoded chunks kept: colour and depth rows of a frame sit in different chunks

    def _batch(self, number: int):
        """The record batch of chunk `number`. Walking forward, every chunk that holds a frame's image is
        kept (least recently used out first beyond CACHE_BYTES), so reading in order is one pass."""
        from rerun.chunk import RrdReader

        if number in self._cache:
            self._cache[number] = self._cache.pop(number)  # most recently used last
            return self._cache[number]
        if self._needed is None:
            self._needed = {r.chunk for fp in self.frames.values() for r in (fp.color, fp.depth)}
        if self._stream is None or number < self._position:
            with warnings.catch_warnings():  # "no footer": already reported when the file was indexed
                warnings.simplefilter("ignore")
                self._stream, self._position = iter(RrdReader(str(self.path)).stream()), -1
        for chunk in self._stream:
            self._position += 1
            if self._position not in self._needed:
                continue
            batch = chunk.to_record_batch()
            self._cache[self._position] = batch
            self._cache_bytes += batch.nbytes
            while len(self._cache) > 2 and self._cache_bytes > self.CACHE_BYTES:
                self._cache_bytes -= self._cache.pop(next(iter(self._cache))).nbytes
            if self._position == number:
                return batch
        raise FrameReadError(f"chunk {number} is missing from {self.path.name} (the file changed?)")

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        fp = self.frames.get(info.index)
        if fp is None:
            raise FrameReadError(f"frame {info.index} is not in this recording's index")
        with self._lock:
            try:
                for number in sorted({fp.color.chunk, fp.depth.chunk}):  # forward, so one pass serves both
                    self._batch(number)
                color = decode_color(self.color_arch, self._batch(fp.color.chunk), fp.color.row)
                depth = decode_depth(self.depth_arch, self._batch(fp.depth.chunk), fp.depth.row, fp.meter)
            except FrameReadError:
                raise
            except Exception as err:
                raise FrameReadError(f"frame {info.index}: cannot read its images ({err})") from None
        size = (depth.shape[1], depth.shape[0])
        if (color.shape[1], color.shape[0]) != size:
            color = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
        return color, depth


# --- the loader ----------------------------------------------------------------------------------


def plan(index: RrdIndex, camera: str | None = None, timeline: str | None = None, sync_tolerance: float = 0.02):
    """(candidate, timeline, infos, frames, skipped, conversions) of the chosen camera."""
    cand, line = choose(index, camera, timeline)
    kind = index.timelines.get(line, "sequence")
    colors = sorted((r for r in index.get(*cand.color) if line in r.times), key=lambda r: r.times[line])
    depths = sorted((r for r in index.get(*cand.depth) if line in r.times), key=lambda r: r.times[line])
    tolerance = 1 if kind == "sequence" else int(round(sync_tolerance * 1e9))
    pairs = associate(np.array([r.times[line] for r in colors], np.int64),
                      np.array([r.times[line] for r in depths], np.int64), tolerance)
    parts = [p for p in _ancestors(cand.camera) if index.get(p, "Transform3D")]
    transforms = [LatestAt(index.get(p, "Transform3D"), line) for p in parts]
    pinhole = LatestAt(index.get(cand.camera, "Pinhole"), line)
    skipped = Counter({"colour without depth": len(colors) - len(pairs)})
    conversions: list[str] = []
    infos, frames = [], {}
    axes_seen = set()
    for i, j in pairs:
        c, d = colors[i], depths[j]
        t = c.times[line]
        ph = pinhole.at(t)
        if ph is None or not _set(ph.values.get("image_from_camera")):
            skipped["no Pinhole at the image's time"] += 1
            continue
        K, res = intrinsics(ph.values)
        A, axes = camera_axes(ph.values)
        axes_seen.add(axes)
        pose = np.eye(4)
        for latest in transforms:
            row = latest.at(t)
            if row is not None:
                pose = pose @ transform_matrix(row.values)
        posed = bool(parts)
        if posed:
            opencv = np.eye(4)
            opencv[:3, :3] = A.T  # OpenCV camera → camera_xyz axes
            pose = pose @ opencv
        dfmt = d.values.get("format") or {}
        depth_size = (int(dfmt["width"]), int(dfmt["height"])) if dfmt else None
        meter = float(d.values.get("meter") or (1000.0 if (dfmt or {}).get("channel_datatype") == 8 else 1.0))
        size = depth_size or res
        if size is None:
            skipped["no image size"] += 1
            continue
        K_out = scale_intrinsics(K, res or size, size) if res and res != size else K
        n = len(infos)
        stamp = _stamp(index, c, line, t)
        infos.append(FrameInfo(n, stamp, K_out, pose if posed else None, size[0], size[1], name=str(t)))
        frames[n] = FramePlan(c, d, meter)
    if not infos:
        raise InputError(
            f"{cand.camera}: none of its {len(colors)} colour image(s) can be used "
            f"({', '.join(f'{n} {w}' for w, n in skipped.items() if n) or 'no depth at the same time'}); "
            f"depth times on {line}: {len(depths)}"
        )
    if index.timelines.get(line) == "sequence" and not any(
        index.timelines.get(n) in ("duration", "timestamp") for n in colors[0].times
    ):
        conversions.append(f"timestamps: {line} sequence numbers at 30 Hz (the recording has no time timeline)")
    for axes in sorted(axes_seen - {"RDF"}):
        conversions.append(f"camera axes {axes} → RDF (OpenCV)")
    res0 = intrinsics(pinhole.at(infos[0].timestamp).values)[1]
    if res0 and res0 != (infos[0].width, infos[0].height):
        conversions.append(f"colour {res0[0]}×{res0[1]} resized to depth's {infos[0].width}×{infos[0].height} (K scaled)")
    return cand, line, infos, frames, +skipped, conversions


SEQUENCE_PERIOD_NS = 33_333_333  # a sequence timeline's steps as time, when the row has no time timeline


def _stamp(index: RrdIndex, row: Row, line: str, t: int) -> int:
    """The frame's time in ns: the timeline's own for time timelines; for a sequence, the row's value on
    a time timeline when it has one, else the sequence number at 30 Hz."""
    if index.timelines.get(line) != "sequence":
        return int(t)
    for name, value in sorted(row.times.items()):
        if index.timelines.get(name) in ("duration", "timestamp"):
            return int(value)
    return int(t) * SEQUENCE_PERIOD_NS


def _ancestors(entity: str) -> list[str]:
    parts = [p for p in entity.split("/") if p]
    return ["/" + "/".join(parts[: k + 1]) for k in range(len(parts))]


OPTIONS = ("camera", "timeline", "sync_tolerance")


def open_rrd(path: str, camera: str | None = None, timeline: str | None = None, sync_tolerance: float = 0.02) -> Scan:
    """Open a Rerun recording's camera as a Scan (options camera=ENTITY, timeline=NAME, sync_tolerance=s)."""
    index = index_for(path)
    if index.damage:
        log.warning("%s: damaged recording, reading what is readable: %s", index.path.name, index.damage)
    cand, line, infos, frames, skipped, conversions = plan(index, camera, timeline, float(sync_tolerance))
    if skipped:
        log.warning("%s: skipped %d colour frame(s): %s", index.path.name, sum(skipped.values()),
                    ", ".join(f"{n} {w}" for w, n in skipped.items()))
    posed = infos[0].cam_to_world is not None
    if not posed:
        log.warning("%s: no Transform3D on %s or above it, frames have no poses; use --poses kiss-icp",
                    index.path.name, cand.camera)
    d0 = frames[0].depth.values.get("format") or {}
    c0 = frames[0].color.values.get("format") or {}
    metadata = {
        "camera": cand.camera,
        "color_entity": f"{cand.color[0]} ({cand.color[1]})",
        "depth_entity": f"{cand.depth[0]} ({cand.depth[1]})",
        "timeline": f"{line} ({index.timelines.get(line)})",
        "cameras": [c.camera for c in candidates(index)],
        "timelines": sorted(index.timelines),
        "application_id": index.application_id,
        "color_resolution": [c0["width"], c0["height"]] if c0 else None,
        "depth_resolution": [d0["width"], d0["height"]] if d0 else None,
        "depth_units": f"1/{frames[0].meter:g} m per unit (DepthImage meter)",
        "camera_convention": "Rerun Pinhole camera_xyz, converted to OpenCV RDF",
        "converted": conversions,
        "skipped": dict(skipped),
        "damage": index.damage,
    }
    return Scan(
        Path(path).stem,
        str(path),
        infos,
        RrdPixels(index.path, cand.color[1], cand.depth[1], frames, None),
        metadata=metadata,
        loader="rrd",
        pose_source=f"rrd Transform3D ({' → '.join(_ancestors(cand.camera))})" if posed else "",
    )


def describe_rrd(path: str, **options) -> dict:
    """Cameras, timelines and entities of a recording (for `inspect`, also when it cannot be run)."""
    index = index_for(path)
    return {
        "path": str(path),
        "application_id": index.application_id,
        "chunks": index.chunks,
        "timelines": dict(index.timelines),
        "cameras": [
            {"camera": c.camera, "color": c.color[0], "depth": c.depth[0], "timelines": c.timelines}
            for c in candidates(index)
        ],
        "pinholes": index.entities("Pinhole"),
        "damage": index.damage or None,
    }


LOADERS = (
    LoaderSpec(
        "rrd",
        detect,
        open_rrd,
        "a Rerun .rrd recording with a Pinhole camera, a colour and a depth image (--opt camera=… timeline=…)",
        5,
    ),
)
