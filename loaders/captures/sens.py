"""ScanNet `.sens` files (version 4, the layout of ScanNet's SensReader `sensorData.h`) read in place.

Layout, little-endian: `uint32 version` (4), `uint64 n` + n bytes sensor name, colour then depth
calibration (each a 4×4 float32 row-major intrinsic and extrinsic), `int32` colour compression (0 raw RGB,
1 PNG, 2 JPEG) and depth compression (0 raw uint16, 1 zlib uint16, 2 OCCI), `uint32` colour W, H and depth
W, H, `float32` depth shift (raw units per metre, 1000), `uint64` frame count; then per frame a 4×4 float32
camera-to-world, `uint64` colour and depth timestamps (µs), `uint64` colour and depth byte counts and the
two payloads; then the IMU frames (ignored).

A scene is 1–5 GB: opening reads only the header and each frame's 96-byte record (seeking past the
payloads), and a frame's pixels are read with one positioned read when asked for. Frames whose pose is not
rigid (ScanNet writes all `-inf` when tracking was lost) are skipped and counted; a file that ends before
the frame count its header claims keeps the frames that are whole and says how many are missing.

Delivered like the ScanNet folder loader: at the depth resolution (`size=depth`), the colour K scaled per
axis (`intrinsics=color`, the Search3D practice) or the depth K (`intrinsics=depth`); `<scene>_vh_clean_2.ply`
beside the file is the mesh, and the exporter's `<name>_gt.npz` or ScanNet's own annotation
(`.aggregation.json` + `_vh_clean_2.0.010000.segs.json`) its ground truth.
"""

from __future__ import annotations

import logging
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from loaders.captures.common import (
    OPENCV_CAMERA,
    InputNotes,
    check_aspect,
    decode_color,
    delivered_K,
    fit_color,
    fit_depth,
    jpeg_reduction,
    local_path,
    parse_size,
)
from loaders.scan_folder.common import DEFAULT_FPS, Skips, find_mesh, read_gt, select, synthetic_stamp
from loaders.spec import LoaderSpec
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose

log = logging.getLogger("search3d_rec")

SENS_VERSION = 4
COLOR_TYPES = {0: "raw", 1: "png", 2: "jpeg"}
DEPTH_TYPES = {0: "raw_ushort", 1: "zlib_ushort", 2: "occi_ushort"}
_CALIB = struct.Struct("<32f")  # intrinsic + extrinsic, 4×4 each
_AFTER_CALIB = struct.Struct("<iiIIIIfQ")  # compressions, sizes, depth shift, frame count
_FRAME = struct.Struct("<16fQQQQ")  # camera-to-world, stamps, payload sizes: 96 bytes
MAX_NAME = 4096
MAX_SIDE = 16384


@dataclass
class SensHeader:
    version: int
    sensor: str
    color_intrinsic: np.ndarray
    color_extrinsic: np.ndarray
    depth_intrinsic: np.ndarray
    depth_extrinsic: np.ndarray
    color_type: int
    depth_type: int
    color_wh: tuple[int, int]
    depth_wh: tuple[int, int]
    depth_shift: float
    num_frames: int
    frames_offset: int  # where the first frame record starts


@dataclass(frozen=True)
class SensFrame:
    offset: int  # of the colour payload; depth follows it
    color_bytes: int
    depth_bytes: int
    cam_to_world: np.ndarray
    stamp_color_us: int
    stamp_depth_us: int


def read_header(fh, path: Path) -> SensHeader:
    """The header, or InputError naming what is wrong."""
    start = fh.read(12)
    if len(start) < 12:
        raise InputError(f"{path} is too short to be a ScanNet .sens file")
    version, name_len = struct.unpack("<IQ", start)
    if version != SENS_VERSION:
        raise InputError(f"{path}: .sens version {version}, this reader reads version {SENS_VERSION}")
    if name_len > MAX_NAME:
        raise InputError(f"{path}: sensor name length {name_len} is not plausible; the file is damaged")
    name = fh.read(name_len)
    calib = [fh.read(_CALIB.size) for _ in range(2)]
    rest = fh.read(_AFTER_CALIB.size)
    if len(name) < name_len or any(len(c) < _CALIB.size for c in calib) or len(rest) < _AFTER_CALIB.size:
        raise InputError(f"{path}: the .sens header is cut short; the file is damaged")
    mats = [np.array(_CALIB.unpack(c), dtype=np.float64).reshape(2, 4, 4) for c in calib]
    ctype, dtype, cw, ch, dw, dh, shift, count = _AFTER_CALIB.unpack(rest)
    if ctype not in COLOR_TYPES or dtype not in DEPTH_TYPES:
        raise InputError(f"{path}: unknown .sens compression (colour {ctype}, depth {dtype})")
    if not (0 < cw <= MAX_SIDE and 0 < ch <= MAX_SIDE and 0 < dw <= MAX_SIDE and 0 < dh <= MAX_SIDE):
        raise InputError(f"{path}: implausible .sens image sizes {cw}x{ch} / {dw}x{dh}; the file is damaged")
    if not (np.isfinite(shift) and shift > 0):
        raise InputError(f"{path}: depth shift {shift} is not a positive number; the file is damaged")
    return SensHeader(
        version,
        name.decode("utf-8", "replace"),
        mats[0][0],
        mats[0][1],
        mats[1][0],
        mats[1][1],
        ctype,
        dtype,
        (cw, ch),
        (dw, dh),
        float(shift),
        int(count),
        fh.tell(),
    )


def index_frames(fh, header: SensHeader, file_size: int) -> tuple[list[SensFrame], str]:
    """Every whole frame record (payloads skipped, not read) and, when the file ends early, why."""
    frames: list[SensFrame] = []
    pos = header.frames_offset
    fh.seek(pos)
    for k in range(header.num_frames):
        record = fh.read(_FRAME.size)
        if len(record) < _FRAME.size:
            return frames, f"the file ends inside frame {k}'s record"
        values = _FRAME.unpack(record)
        csize, dsize = values[18], values[19]
        payload = pos + _FRAME.size
        if payload + csize + dsize > file_size:
            return frames, f"the file ends inside frame {k}'s images"
        T = np.array(values[:16], dtype=np.float64).reshape(4, 4)
        frames.append(SensFrame(payload, int(csize), int(dsize), T, int(values[16]), int(values[17])))
        pos = payload + csize + dsize
        fh.seek(pos)
    return frames, ""


def detect_sens(uri: str) -> bool:
    """A ScanNet .sens file by its content (version 4, a short printable sensor name, known compressions),
    whatever its name; a file named `.sens` is claimed too, so that a damaged one gets this loader's error."""
    path = local_path(uri)
    if path is None or not path.is_file():
        return False
    try:
        with path.open("rb") as fh:
            header = read_header(fh, path)
    except (InputError, OSError):
        return path.suffix.lower() == ".sens"
    return header.sensor.isprintable() or path.suffix.lower() == ".sens"


class SensPixels:
    """`read_pixels` for a .sens file: one positioned read per frame, decoded and fitted to `size`."""

    def __init__(self, path: Path, header: SensHeader, frames: dict[str, SensFrame], size: tuple[int, int],
                 depth_shift: float) -> None:
        self.path = path
        self.header = header
        self.frames = frames
        self.size = size
        self.depth_shift = depth_shift
        self.reduce = jpeg_reduction(header.color_wh, size) if header.color_type == 2 else 1
        self._fh = path.open("rb")  # kept open; positioned reads need no shared seek state

    def __del__(self) -> None:
        fh = getattr(self, "_fh", None)
        if fh is not None:
            fh.close()

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        entry = self.frames.get(info.name)
        if entry is None:
            raise FrameReadError(f"frame {info.name!r} is not part of {self.path.name}")
        try:
            data = os.pread(self._fh.fileno(), entry.color_bytes + entry.depth_bytes, entry.offset)
        except OSError as err:
            raise FrameReadError(f"cannot read frame {info.name} of {self.path.name} ({err})") from None
        if len(data) < entry.color_bytes + entry.depth_bytes:
            raise FrameReadError(f"frame {info.name} of {self.path.name} is cut short")
        color = self._color(data[: entry.color_bytes], info.name)
        depth = self._depth(data[entry.color_bytes :], info.name)
        return fit_color(color, self.size), fit_depth(depth, self.size)

    def _color(self, data: bytes, name: str) -> np.ndarray:
        cw, ch = self.header.color_wh
        if self.header.color_type == 0:
            if len(data) != cw * ch * 3:
                raise FrameReadError(f"frame {name}: raw colour has {len(data)} bytes, expected {cw * ch * 3}")
            return np.frombuffer(data, np.uint8).reshape(ch, cw, 3)
        return decode_color(data, f"frame {name}", self.reduce)

    def _depth(self, data: bytes, name: str) -> np.ndarray:
        dw, dh = self.header.depth_wh
        if self.header.depth_type == 1:
            try:
                data = zlib.decompress(data)
            except zlib.error as err:
                raise FrameReadError(f"frame {name}: depth does not inflate ({err})") from None
        if len(data) != dw * dh * 2:
            raise FrameReadError(f"frame {name}: depth has {len(data)} bytes, expected {dw * dh * 2}")
        raw = np.frombuffer(data, "<u2").reshape(dh, dw)
        return raw.astype(np.float32) * np.float32(1.0 / self.depth_shift)


def _stamps(frames: list[SensFrame], fps: float) -> tuple[list[int], str]:
    """Nanosecond stamps from the colour timestamps (µs) when they increase, else synthesised."""
    us = [f.stamp_color_us for f in frames]
    if len(us) > 1 and all(b > a for a, b in zip(us, us[1:], strict=False)) and us[0] > 0:
        return [u * 1000 for u in us], "colour timestamps (µs)"
    return [synthetic_stamp(k, fps) for k in range(len(frames))], f"synthesised at {fps:g} Hz (the file's are not increasing)"


def open_sens(
    path: str,
    intrinsics: str = "color",
    size: str = "depth",
    depth_scale: float | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    fps: float = DEFAULT_FPS,
    load_mesh: bool = True,
) -> Scan:
    """Open a ScanNet .sens file (see module docstring). `depth_scale` overrides the header's depth shift."""
    file = Path(path)
    if intrinsics not in ("color", "depth"):
        raise InputError(f"intrinsics must be 'color' or 'depth', got {intrinsics!r}")
    try:
        file_size = file.stat().st_size
        with file.open("rb") as fh:
            header = read_header(fh, file)
            entries, cut = index_frames(fh, header, file_size)
    except OSError as err:
        raise InputError(f"cannot read {file} ({err.strerror or err})") from None
    if header.depth_type == 2:
        raise InputError(f"{file}: OCCI depth compression needs Occipital's closed codec; re-export with zlib depth")
    shift = float(depth_scale) if depth_scale is not None else header.depth_shift
    out_wh = parse_size(size, header.color_wh, header.depth_wh)
    check_aspect(header.color_wh, header.depth_wh, str(file))
    if intrinsics == "color":
        K = delivered_K(header.color_intrinsic[:3, :3], header.color_wh, out_wh)
    else:
        K = delivered_K(header.depth_intrinsic[:3, :3], header.depth_wh, out_wh)
    K[2] = (0.0, 0.0, 1.0)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"{file}: the {intrinsics} intrinsics have no positive focal length")

    skips = Skips()
    missing = header.num_frames - len(entries) if cut else 0
    stamps, stamp_source = _stamps(entries, fps)
    positions = select(list(range(len(entries))), stride, max_frames)
    infos, by_name = [], {}
    for k in positions:
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        entry = entries[k]
        if not is_valid_pose(entry.cam_to_world):
            skips.add("invalid pose (-inf: tracking lost)" if np.isneginf(entry.cam_to_world).any() else "invalid pose", str(k))
            continue
        infos.append(FrameInfo(k, stamps[k], K.copy(), entry.cam_to_world, out_wh[0], out_wh[1], name=str(k)))
        by_name[str(k)] = entry
    valid = sum(is_valid_pose(e.cam_to_world) for e in entries)
    said = ([f"{missing} missing ({cut}; its header claims {header.num_frames})"] if missing else []) + (
        [skips.summary()] if skips.count else []
    )
    if not infos:
        raise InputError(f"{file} has no usable frame: {'; '.join(said) or 'it holds no frame'}")
    if said:
        log.warning("sens %s: skipped %d of %d frame(s): %s", file.name, skips.count + missing,
                    header.num_frames, "; ".join(said))

    notes = InputNotes(
        f"ScanNet .sens v{header.version} ({header.sensor}; colour {COLOR_TYPES[header.color_type]}, depth "
        f"{DEPTH_TYPES[header.depth_type]})",
        frames_in_file=header.num_frames,
        valid_poses=valid,
        color_resolution=header.color_wh,
        depth_resolution=header.depth_wh,
        delivered_resolution=out_wh,
        depth_units=f"uint16 ÷ {shift:g} = metres",
        camera_convention=OPENCV_CAMERA + " (camera-to-world as stored)",
        world="as stored (ScanNet: z-up, the mesh's frame)",
    )
    notes.resized("colour", header.color_wh, f", {intrinsics} K scaled per axis" if intrinsics == "color" else "")
    notes.resized("depth", header.depth_wh, " (nearest)")
    scene = file.stem
    mesh = find_mesh(file.parent, f"{scene}_vh_clean_2.ply") if load_mesh else None
    gt = read_gt(file.parent, mesh, scene) if mesh is not None else None
    if mesh is None:
        notes.lacks.append("mesh (TSDF fusion of the frames)")
    if gt is None:
        notes.lacks.append("ground truth")
    scan = Scan(
        scene,
        str(file),
        infos,
        SensPixels(file, header, by_name, out_wh, shift),
        mesh=mesh,
        gt=gt,
        metadata={
            "input": notes.as_dict(),
            "depth_scale": shift,
            "intrinsics": intrinsics,
            "timestamps": stamp_source,
            "skipped_at_open": skips.count,
        },
        loader="sens",
        pose_source="sens camera-to-world",
    )
    scan.skipped_frames.extend(skips.messages())
    if missing:
        scan.skipped_frames.append(f"frames {len(entries)}..{header.num_frames - 1}: missing ({cut})")
    scan.metadata["skipped_at_open"] = skips.count + missing
    return scan


LOADERS = (LoaderSpec("sens", detect_sens, open_sens, "ScanNet .sens file (version 4)", 20),)
