"""ScanNet++ iPhone captures: a scene's `iphone/` folder (or the scene folder holding it), read in place.

Read: `rgb.mkv` (the colour video, 1920×1440, decoded with PyAV: frame i is the i-th frame in
presentation order), `depth.bin` (LiDAR depth, 256×192), and the poses and intrinsics from
`pose_intrinsic_imu.json` (`frame_%06d` → `intrinsic` 3×3 for the colour size, `aligned_pose` 4×4
camera-to-world in the laser scan's frame, OpenCV camera axes, `timestamp`) or from the COLMAP model in
`colmap/` (world→camera, read with pycolmap; only the registered frames). `depth.bin` is one raw-DEFLATE
stream of float32 metres for all frames, or per frame a `uint32` byte count and a block: LZ4 of uint16
millimetres or raw DEFLATE of float32 metres; the depth size follows from a frame's byte count and the
colour's aspect ratio (`depth_size=WxH` overrides).

Frames are decoded on demand: opening demuxes the video once (packet times, no decoding) and indexes
`depth.bin` (block offsets; for the single-stream variant a decoder checkpoint every 8 MB), so a frame
is reached by seeking to the key frame before it. Depth is registered to colour by scaling (same field of
view) and both are delivered at `size` (default `auto`: colour reduced to at most 640 px on the long side)
with K scaled per axis. `scans/mesh_aligned_0.05.ply` of the scene is the mesh when the poses are aligned.
"""

from __future__ import annotations

import json
import logging
import os
import re
import struct
import threading
import zlib
from pathlib import Path

import numpy as np

from loaders.captures.common import (
    EBML_MAGIC,
    OPENCV_CAMERA,
    InputNotes,
    check_aspect,
    clean_depth,
    delivered_K,
    fit_color,
    fit_depth,
    head,
    invert_rigid,
    local_path,
    parse_size,
)
from loaders.scan_folder.common import Skips, read_mesh, select
from loaders.spec import LoaderSpec
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose

log = logging.getLogger("search3d_rec")

POSE_JSON = "pose_intrinsic_imu.json"
MESH = "scans/mesh_aligned_0.05.ply"
CHECKPOINT_BYTES = 8 << 20  # single-stream depth.bin: a decoder copy every 8 MB of output (~40 frames)
_FRAME_KEY = re.compile(r"^frame_(\d+)$")
_IMAGE_NAME = re.compile(r"frame_(\d+)\.\w+$")


def iphone_dir(path: Path) -> Path | None:
    """The folder with `rgb.mkv` and `depth.bin`: `path` itself or its `iphone/`."""
    for d in (path, path / "iphone"):
        if (d / "rgb.mkv").is_file() and (d / "depth.bin").is_file():
            return d
    return None


def detect_scannetpp(uri: str) -> bool:
    path = local_path(uri)
    if path is None or not path.is_dir():
        return False
    d = iphone_dir(path)
    return bool(d and head(d / "rgb.mkv", 4) == EBML_MAGIC and ((d / POSE_JSON).is_file() or (d / "colmap").is_dir()))


# ---------------------------------------------------------------------------------------------- video


class VideoFrames:
    """The frames of a video by index, decoded on demand: one demux pass indexes the presentation times,
    then reading frame i decodes forward from the last frame read or seeks to the key frame before i."""

    def __init__(self, path: Path) -> None:
        import av

        self.path = path
        self._lock = threading.Lock()
        try:
            with av.open(str(path)) as container:
                if not container.streams.video:
                    raise InputError(f"{path} has no video stream")
                stream = container.streams.video[0]
                pts, keys = [], []
                for packet in container.demux(stream):
                    if packet.pts is None or packet.size == 0:
                        continue
                    pts.append(packet.pts)
                    if packet.is_keyframe:
                        keys.append(packet.pts)
                self.width, self.height = stream.codec_context.width, stream.codec_context.height
                self.time_base = float(stream.time_base) if stream.time_base else 0.0
        except av.FFmpegError as err:
            raise InputError(f"{path} is not a readable video ({err}); the file may be damaged") from None
        self.pts = sorted(pts)
        self.keys = np.array(sorted(keys), dtype=np.int64)
        self._container = None
        self._frames = None
        self._last = None  # pts of the last decoded frame

    def __len__(self) -> int:
        return len(self.pts)

    def __del__(self) -> None:
        container = getattr(self, "_container", None)
        if container is not None:
            container.close()

    def _open(self, target: int) -> None:
        import av

        if self._container is None:
            self._container = av.open(str(self.path))
        stream = self._container.streams.video[0]
        self._container.seek(int(target), stream=stream, backward=True, any_frame=False)
        self._frames = self._container.decode(stream)
        self._last = None

    def read(self, index: int, size: tuple[int, int]) -> np.ndarray:
        """Frame `index` as RGB uint8 at `size` (W, H), scaled by FFmpeg's area filter."""
        import av

        if not 0 <= index < len(self.pts):
            raise FrameReadError(f"{self.path.name} has no frame {index}")
        target = self.pts[index]
        with self._lock:
            k = int(np.searchsorted(self.keys, target, side="right")) - 1
            key = int(self.keys[k]) if k >= 0 else self.pts[0]
            if self._frames is None or self._last is None or target <= self._last or key > self._last:
                self._open(key)
            try:
                for frame in self._frames:
                    self._last = frame.pts
                    if frame.pts is None or frame.pts < target:
                        continue
                    if frame.pts > target:
                        break
                    return frame.to_ndarray(width=size[0], height=size[1], format="rgb24", interpolation="AREA")
            except (av.FFmpegError, ValueError) as err:
                self._frames = None
                raise FrameReadError(f"{self.path.name}: frame {index} does not decode ({err})") from None
            self._frames = None
            raise FrameReadError(f"{self.path.name}: frame {index} is missing from the stream")


# ---------------------------------------------------------------------------------------------- depth.bin


class DepthBin:
    """The frames of `depth.bin` by index (see module docstring for the variants)."""

    def __init__(self, path: Path, color_wh: tuple[int, int], depth_size: tuple[int, int] | None,
                 frames_hint: int = 0) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._fh = path.open("rb")
        self.size_bytes = path.stat().st_size
        self.damage = ""
        self.blocks = self._index_blocks()
        self._state = None  # stream variant: (output offset, input offset, decoder, pending output)
        if self.blocks is not None:
            self.variant = "per-frame LZ4 / DEFLATE blocks"
            pixels = self._decode_block(0).size
        else:
            self.variant = "one raw-DEFLATE stream of float32"
            total = self._index_stream()
            values = total // 4
            if depth_size:
                pixels = depth_size[0] * depth_size[1]
            elif frames_hint and values % frames_hint == 0:  # one depth frame per video frame
                pixels = values // frames_hint
            else:
                pixels = _pixels_from_total(values, color_wh)
        self.wh = tuple(depth_size) if depth_size is not None else _shape_of(pixels, color_wh, path)
        self.frame_bytes = self.wh[0] * self.wh[1] * 4
        self.count = len(self.blocks) if self.blocks is not None else total // self.frame_bytes

    def __del__(self) -> None:
        fh = getattr(self, "_fh", None)
        if fh is not None:
            fh.close()

    def _pread(self, n: int, offset: int) -> bytes:
        return os.pread(self._fh.fileno(), n, offset)

    # per-frame blocks: uint32 size + payload, back to back to the end of the file
    def _index_blocks(self) -> list[tuple[int, int]] | None:
        blocks, pos = [], 0
        while pos < self.size_bytes:
            head4 = self._pread(4, pos)
            n = struct.unpack("<I", head4)[0] if len(head4) == 4 else 0
            if n == 0 or pos + 4 + n > self.size_bytes:
                if blocks and len(blocks) >= 2:  # a cut last block: the whole ones are kept
                    self.damage = f"the file ends inside depth frame {len(blocks)}"
                    return blocks
                return None
            blocks.append((pos + 4, n))
            pos += 4 + n
        return blocks or None

    def _decode_block(self, k: int, wh: tuple[int, int] | None = None) -> np.ndarray:
        import lz4.block

        offset, n = self.blocks[k]
        data = self._pread(n, offset)
        limit = (wh[0] * wh[1] * 2) if wh else 64 * 1024 * 1024
        try:
            raw = lz4.block.decompress(data, uncompressed_size=limit)
            return np.frombuffer(raw, "<u2").astype(np.float32) * np.float32(1e-3)
        except lz4.block.LZ4BlockError:
            pass
        try:
            raw = zlib.decompress(data, -zlib.MAX_WBITS)
        except zlib.error as err:
            raise FrameReadError(f"{self.path.name}: depth frame {k} is neither LZ4 nor DEFLATE ({err})") from None
        if len(raw) % 4:
            raise FrameReadError(f"{self.path.name}: depth frame {k} has {len(raw)} bytes, not float32")
        return np.frombuffer(raw, "<f4").copy()

    # one stream: inflated once at open, keeping a decoder copy every CHECKPOINT_BYTES of output
    def _index_stream(self) -> int:
        inflater = zlib.decompressobj(-zlib.MAX_WBITS)
        pos = produced = 0
        next_mark = 0
        self.checkpoints: list[tuple[int, int, object]] = []
        while pos < self.size_bytes:
            if produced >= next_mark:
                self.checkpoints.append((produced, pos, inflater.copy()))
                next_mark = produced + CHECKPOINT_BYTES
            data = self._pread(1 << 20, pos)
            try:
                out = inflater.decompress(data)
            except zlib.error as err:
                if not produced:
                    raise InputError(f"{self.path} is not a depth.bin this reader knows ({err})") from None
                self.damage = f"the depth stream is damaged after {produced} bytes ({err})"
                break
            pos += len(data)
            produced += len(out)
            if inflater.eof:
                break
        else:
            if not inflater.eof and produced:
                self.damage = "the depth stream is cut short"
        return produced

    def _stream_frame(self, k: int) -> np.ndarray:
        start, end = k * self.frame_bytes, (k + 1) * self.frame_bytes
        if self._state is not None and self._state[0] <= start:
            out_at, pos, inflater, pending = self._state
        else:
            out_at, pos, inflater = next(c for c in reversed(self.checkpoints) if c[0] <= start)
            inflater, pending = inflater.copy(), bytearray()
        if out_at < start and len(pending) < start - out_at:  # frames before this one are not kept
            out_at += len(pending)
            pending = bytearray()
        while out_at + len(pending) < end and pos < self.size_bytes:
            data = self._pread(256 * 1024, pos)
            pos += len(data)
            try:
                pending += inflater.decompress(data)
            except zlib.error as err:
                raise FrameReadError(f"{self.path.name}: depth frame {k} is damaged ({err})") from None
            if out_at + len(pending) < start:
                out_at += len(pending)
                pending = bytearray()
        if out_at + len(pending) < end:
            raise FrameReadError(f"{self.path.name}: depth frame {k} is past the end of the stream")
        flat = np.frombuffer(bytes(pending[start - out_at : end - out_at]), "<f4").copy()
        self._state = (end, pos, inflater, pending[end - out_at :])
        return flat

    def read(self, k: int) -> np.ndarray:
        if not 0 <= k < self.count:
            raise FrameReadError(f"{self.path.name} has no depth frame {k}")
        with self._lock:
            flat = self._decode_block(k, self.wh) if self.blocks is not None else self._stream_frame(k)
        w, h = self.wh
        if flat.size != w * h:
            raise FrameReadError(f"{self.path.name}: depth frame {k} has {flat.size} values, expected {w}x{h}")
        return clean_depth(flat.reshape(h, w))


def _pixels_from_total(values: int, color_wh) -> int:
    """The per-frame pixel count of a stream of `values` floats: the 256×192 of ScanNet++ when it divides,
    else the largest frame with the colour's aspect ratio that divides it."""
    if values and values % (256 * 192) == 0 and abs(color_wh[0] / color_wh[1] - 256 / 192) < 0.01:
        return 256 * 192
    aspect = color_wh[0] / color_wh[1]
    for h in range(min(2048, int(np.sqrt(values / aspect)) + 1), 0, -1):
        w = int(round(h * aspect))
        if w * h and values % (w * h) == 0 and abs(w / h - aspect) < 0.01:
            return w * h
    raise InputError("cannot tell the depth.bin frame size; pass --opt depth_size=WxH")


def _shape_of(pixels: int, color_wh, path: Path) -> tuple[int, int]:
    aspect = color_wh[0] / color_wh[1]
    h = int(round(np.sqrt(pixels / aspect))) if pixels else 0
    w = int(round(h * aspect))
    if not pixels or w * h != pixels:
        raise InputError(f"{path}: cannot tell the depth frame size from {pixels} values; pass --opt depth_size=WxH")
    return w, h


# ---------------------------------------------------------------------------------------------- poses


def _json_poses(path: Path) -> tuple[dict[int, tuple[np.ndarray | None, np.ndarray | None, float | None]], str]:
    """frame → (camera-to-world, 3×3 K, timestamp s) from pose_intrinsic_imu.json, and the pose key used."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{path} is not readable JSON ({err})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected an object keyed frame_000000, frame_000001, ...")
    out, key_used = {}, "aligned_pose"
    if not any(isinstance(v, dict) and "aligned_pose" in v for v in doc.values()):
        key_used = "pose"
    for key, entry in doc.items():
        m = _FRAME_KEY.match(str(key))
        if not m or not isinstance(entry, dict):
            continue
        T = K = None
        try:
            T = np.array(entry[key_used], dtype=np.float64).reshape(4, 4)
        except (KeyError, TypeError, ValueError):
            T = None
        try:
            K = np.array(entry["intrinsic"], dtype=np.float64).reshape(3, 3)
        except (KeyError, TypeError, ValueError):
            K = None
        t = entry.get("timestamp")
        out[int(m.group(1))] = (T, K, float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None)
    return out, key_used


_PINHOLE_MODELS = {"PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"}


def _colmap_camera(camera) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(K in OpenCV's pixel convention, OpenCV distortion coefficients, (W, H)) of a COLMAP camera."""
    model = camera.model.name if hasattr(camera.model, "name") else str(camera.model)
    p = list(camera.params)
    if model not in _PINHOLE_MODELS:
        raise InputError(f"COLMAP camera model {model} is not supported here; use the JSON poses (--opt poses=json)")
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        dist = [p[3] if len(p) > 3 else 0.0, p[4] if len(p) > 4 else 0.0, 0.0, 0.0]
    else:
        fx, fy, cx, cy = p[:4]
        dist = list(p[4:8]) + [0.0] * (4 - len(p[4:8]))
    K = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]])
    return K, np.array(dist, dtype=np.float64), (int(camera.width), int(camera.height))


def _colmap_poses(folder: Path):
    """frame → (camera-to-world, K, None) and the distortion per frame from a COLMAP model (pycolmap)."""
    import pycolmap

    try:
        rec = pycolmap.Reconstruction(str(folder))
    except (RuntimeError, ValueError, OSError) as err:
        raise InputError(f"{folder} is not a readable COLMAP model ({err})") from None
    out, dist = {}, {}
    for image in rec.images.values():
        m = _IMAGE_NAME.search(image.name)
        if not m:
            continue
        K, d, _ = _colmap_camera(rec.cameras[image.camera_id])
        w2c = np.eye(4)
        w2c[:3, :] = np.asarray(image.cam_from_world().matrix(), dtype=np.float64)
        out[int(m.group(1))] = (invert_rigid(w2c), K, None)
        dist[int(m.group(1))] = d
    return out, dist


class ScannetppPixels:
    """`read_pixels`: video frame + depth.bin frame of one index, undistorted when the camera is, fitted."""

    def __init__(self, video: VideoFrames, depth: DepthBin, size, undistort: dict[str, tuple]) -> None:
        self.video = video
        self.depth = depth
        self.size = tuple(size)
        self.undistort = undistort

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        k = int(info.name)
        maps = self.undistort.get(info.name)
        color = self.video.read(k, self.size)
        depth = fit_depth(self.depth.read(k), self.size)
        if maps is not None:
            import cv2

            mx, my = maps
            color = cv2.remap(color, mx, my, cv2.INTER_LINEAR)
            depth = cv2.remap(depth, mx, my, cv2.INTER_NEAREST)
        return fit_color(color, self.size), depth


def open_scannetpp(
    path: str,
    poses: str = "auto",
    size: str = "auto",
    depth_size: str | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    load_mesh: bool = True,
) -> Scan:
    """Open a ScanNet++ iPhone folder (see module docstring). `poses`: auto (JSON, else COLMAP), json, colmap."""
    import cv2

    folder = iphone_dir(Path(path))
    if folder is None:
        raise InputError(f"{path} has no rgb.mkv and depth.bin (a ScanNet++ scene's iphone/ folder)")
    if poses not in ("auto", "json", "colmap"):
        raise InputError(f"poses must be auto, json or colmap, got {poses!r}")
    source = poses
    if poses == "auto":
        source = "json" if (folder / POSE_JSON).is_file() else "colmap"
    if source == "json":
        table, key_used = _json_poses(folder / POSE_JSON)
        distortion: dict[int, np.ndarray] = {}
        pose_note = f"{POSE_JSON} {key_used} (camera-to-world)"
    else:
        if not (folder / "colmap").is_dir():
            raise InputError(f"{folder} has no colmap/ model; use --opt poses=json")
        table, distortion = _colmap_poses(folder / "colmap")
        key_used = "colmap"
        pose_note = "COLMAP images (world→camera, inverted)"
    video = VideoFrames(folder / "rgb.mkv")
    color_wh = (video.width, video.height)
    dsize = None
    if depth_size is not None:
        dsize = parse_size(str(depth_size), color_wh, color_wh, "depth_size")
    depth = DepthBin(folder / "depth.bin", color_wh, dsize, len(video))
    check_aspect(color_wh, depth.wh, str(folder))
    out_wh = parse_size(size, color_wh, depth.wh)

    count = max(len(video), depth.count)
    skips, infos, undistort = Skips(), [], {}
    for k in select(list(range(count)), stride, max_frames):
        if max_frames is not None and len(infos) >= int(max_frames):
            break
        T, K, t = table.get(k, (None, None, None))
        reason = ("missing video frame" if k >= len(video) else (f"missing depth frame ({depth.damage})" if depth.damage else "missing depth frame") if k >= depth.count else
                  "no pose" if T is None else "invalid pose" if not is_valid_pose(T) else
                  "no intrinsics" if K is None or not (K[0, 0] > 0 and K[1, 1] > 0) else "")
        if reason:
            skips.add(reason, str(k))
            continue
        stamp = t if t is not None else (video.pts[k] * video.time_base if video.time_base else k / 30.0)
        K_out = delivered_K(K, color_wh, out_wh)
        d = distortion.get(k)
        if d is not None and np.any(d != 0):
            undistort[str(k)] = cv2.initUndistortRectifyMap(K_out, d, None, K_out, out_wh, cv2.CV_32FC1)
        infos.append(FrameInfo(k, int(round(stamp * 1e9)), K_out, T, out_wh[0], out_wh[1], name=str(k)))
    if not infos:
        raise InputError(f"{folder} has no usable frame: {skips.summary() or 'no frame'}")
    skips.report("scannetpp", folder, len(infos))

    notes = InputNotes(
        "ScanNet++ iPhone (rgb.mkv, depth.bin)",
        frames_in_file=count,
        valid_poses=sum(1 for v in table.values() if v[0] is not None and is_valid_pose(v[0])),
        color_resolution=color_wh,
        depth_resolution=depth.wh,
        delivered_resolution=out_wh,
        depth_units=f"depth.bin, {depth.variant} (metres; LZ4 blocks are millimetres)",
        camera_convention=OPENCV_CAMERA + f"; poses from {pose_note}",
        world="the laser scan's (aligned, z-up)" if key_used in ("aligned_pose", "colmap") else "ARKit's session world",
    )
    if source == "colmap":
        notes.converted.append("COLMAP world→camera inverted; principal point −0.5 px (COLMAP pixel centres)")
    if undistort:
        notes.converted.append(f"{len(undistort)} frame(s) undistorted to the pinhole K")
    notes.resized("colour", color_wh, ", K scaled per axis")
    notes.resized("depth", depth.wh, " (nearest; registered to colour by scaling)")
    scene = folder.parent if folder.name == "iphone" else folder
    mesh = None
    if load_mesh and key_used in ("aligned_pose", "colmap") and (scene / MESH).is_file():
        mesh = read_mesh(scene / MESH)
    if mesh is None:
        notes.lacks.append("mesh (TSDF fusion of the frames)")
    notes.lacks.append("ground truth (segments_anno.json is not read)")
    scan = Scan(
        scene.name,
        str(folder),
        infos,
        ScannetppPixels(video, depth, out_wh, undistort),
        mesh=mesh,
        metadata={"input": notes.as_dict(), "poses": source, "skipped_at_open": skips.count},
        loader="scannetpp",
        pose_source=pose_note,
    )
    scan.skipped_frames.extend(skips.messages())
    return scan


LOADERS = (
    LoaderSpec(
        "scannetpp",
        detect_scannetpp,
        open_scannetpp,
        "ScanNet++ iPhone folder (iphone/ with rgb.mkv, depth.bin, pose_intrinsic_imu.json or colmap/)",
        20,
    ),
)
