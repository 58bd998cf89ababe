"""Decoding for robot-log messages: image encodings, JPEG/PNG, compressedDepth (PNG and RVL), the fields
of image / calibration / transform / pose messages (ROS 2 and Foxglove), and the per-file message
decoders. Pure functions over bytes, decoded messages and numpy arrays (PointCloud2 in `pointcloud`, lens
undistortion and depth registration in `undistort`).

Colour comes out as (H, W, 3) uint8 RGB; depth as (H, W) float32 metres with 0 = invalid.
"""

from __future__ import annotations

import contextlib
import io
import struct
from dataclasses import dataclass

import cv2
import numpy as np

from loaders.codec import imdecode
from loaders.tf_tree import clean_frame, make_transform
from search3d_rec.errors import InputError
from search3d_rec.scan import scale_intrinsics

# encoding → (numpy dtype, channels); REP 118 names plus the Foxglove aliases
RAW_LAYOUTS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "8UC3": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "8UC4": ("u1", 4),
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "16UC1": ("u2", 1),
    "mono16": ("u2", 1),
    "32FC1": ("f4", 1),
    "yuv422": ("u1", 2),
    "uyvy": ("u1", 2),
    "yuyv": ("u1", 2),
    "yuv422_yuy2": ("u1", 2),
    "bayer_rggb8": ("u1", 1),
    "bayer_bggr8": ("u1", 1),
    "bayer_gbrg8": ("u1", 1),
    "bayer_grbg8": ("u1", 1),
}
DEPTH_ENCODINGS = frozenset({"16UC1", "mono16", "32FC1"})
COLOR_ENCODINGS = frozenset(RAW_LAYOUTS) - DEPTH_ENCODINGS
_TO_RGB = {
    "bgr8": cv2.COLOR_BGR2RGB,
    "8UC3": cv2.COLOR_BGR2RGB,
    "rgba8": cv2.COLOR_RGBA2RGB,
    "bgra8": cv2.COLOR_BGRA2RGB,
    "8UC4": cv2.COLOR_BGRA2RGB,
    "mono8": cv2.COLOR_GRAY2RGB,
    "8UC1": cv2.COLOR_GRAY2RGB,
    "yuv422": cv2.COLOR_YUV2RGB_UYVY,
    "uyvy": cv2.COLOR_YUV2RGB_UYVY,
    "yuyv": cv2.COLOR_YUV2RGB_YUYV,
    "yuv422_yuy2": cv2.COLOR_YUV2RGB_YUYV,
    # OpenCV names Bayer patterns by the second row, hence the apparent swap
    "bayer_rggb8": cv2.COLOR_BayerBG2RGB,
    "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
    "bayer_gbrg8": cv2.COLOR_BayerGR2RGB,
    "bayer_grbg8": cv2.COLOR_BayerGB2RGB,
}
COMPRESSED_DEPTH_HEADER = struct.Struct("<iff")  # format (0 = inverse depth), depthParam[0], depthParam[1]


def unsupported(encoding: str) -> InputError:
    return InputError(
        f"unsupported image encoding {encoding!r}; supported: {', '.join(sorted(RAW_LAYOUTS))}, "
        "jpeg/png compressed images and compressedDepth png/rvl"
    )


def raw_pixels(
    encoding: str, width: int, height: int, step: int, data: bytes, bigendian: bool = False
) -> np.ndarray:
    """The pixel array of a raw image buffer, row padding removed, in native byte order."""
    if encoding not in RAW_LAYOUTS:
        raise unsupported(encoding)
    dtype_code, channels = RAW_LAYOUTS[encoding]
    dtype = np.dtype(dtype_code).newbyteorder(">" if bigendian else "<")
    row_bytes = width * channels * dtype.itemsize
    step = step or row_bytes
    if step < row_bytes or len(data) < step * (height - 1) + row_bytes:
        raise ValueError(f"{encoding} image {width}×{height} (step {step}) needs more than {len(data)} bytes")
    buf = np.frombuffer(data, dtype=np.uint8, count=min(len(data), step * height))
    if len(buf) < step * height:  # a last row without padding
        buf = np.concatenate([buf, np.zeros(step * height - len(buf), np.uint8)])
    rows = buf.reshape(height, step)[:, :row_bytes]
    arr = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    arr = arr.astype(dtype.newbyteorder("="), copy=False)
    return arr[..., 0] if channels == 1 else arr


def to_rgb(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a colour-encoded pixel array."""
    if encoding == "rgb8":
        return pixels
    if encoding not in _TO_RGB:
        raise unsupported(encoding)
    return cv2.cvtColor(np.ascontiguousarray(pixels), _TO_RGB[encoding])


def to_depth_m(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """float32 metres, 0 = invalid: 16UC1/mono16 are millimetres, 32FC1 metres with NaN/±inf invalid."""
    if encoding in ("16UC1", "mono16"):
        return pixels.astype(np.float32) / np.float32(1000.0)
    if encoding == "32FC1":
        depth = pixels.astype(np.float32, copy=True)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        return depth
    raise unsupported(encoding)


def decode_raw(encoding: str, width: int, height: int, step: int, data: bytes, bigendian: bool = False):
    """("color", RGB) or ("depth", metres) from a raw image message's fields."""
    pixels = raw_pixels(encoding, width, height, step, data, bigendian)
    if encoding in DEPTH_ENCODINGS:
        return "depth", to_depth_m(pixels, encoding)
    return "color", to_rgb(pixels, encoding)


def parse_compressed_format(fmt: str) -> tuple[str, str, str]:
    """(kind, original encoding, codec) of a CompressedImage `format` string.

    kind is "compressedDepth" or "image"; e.g. "16UC1; compressedDepth png" → ("compressedDepth",
    "16UC1", "png"), "rgb8; jpeg compressed bgr8" → ("image", "rgb8", "jpeg"), "jpeg" → ("image", "", "jpeg").
    """
    text = fmt.strip()
    enc, _, rest = text.partition(";") if ";" in text else ("", "", text)
    enc, words = enc.strip(), rest.split()
    if "compressedDepth" in words:
        after = words[words.index("compressedDepth") + 1 :]
        return "compressedDepth", enc or "16UC1", (after[0].lower() if after else "png")
    codec = next(
        (w.lower() for w in words if w.lower() in ("jpeg", "jpg", "png", "webp", "avif", "tiff")), ""
    )
    return "image", enc, "jpeg" if codec == "jpg" else codec


def decode_compressed(fmt: str, data: bytes):
    """("color", RGB) or ("depth", metres) from a CompressedImage's format and data."""
    kind, enc, codec = parse_compressed_format(fmt)
    if kind == "compressedDepth":
        return "depth", decode_compressed_depth(enc, codec, data)
    if codec not in ("jpeg", "png", "webp", "tiff", ""):
        raise unsupported(fmt)
    img, said = imdecode(bytes(data), cv2.IMREAD_UNCHANGED)
    if img is None:
        why = f": {said[:100]}" if said else ""
        raise ValueError(f"could not decode {fmt!r} image data ({len(data)} bytes){why}")
    if img.dtype == np.uint16 and img.ndim == 2:
        return "depth", to_depth_m(img, "16UC1")
    if img.dtype == np.float32 and img.ndim == 2:
        return "depth", to_depth_m(img, "32FC1")
    if img.dtype != np.uint8:
        raise unsupported(f"{fmt} ({img.dtype})")
    if img.ndim == 2:
        return "color", cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return "color", cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def decode_compressed_depth(encoding: str, codec: str, data: bytes) -> np.ndarray:
    """compressedDepth payload → float32 metres (0 = invalid).

    data = 12-byte header (int32 format, float32 A, float32 B) + PNG or (uint32 cols, rows, RVL stream).
    16UC1 values are millimetres; 32FC1 values are quantised inverse depth q with depth = A / (q − B).
    """
    if len(data) < COMPRESSED_DEPTH_HEADER.size:
        raise ValueError(f"compressedDepth data too short ({len(data)} bytes)")
    _, a, b = COMPRESSED_DEPTH_HEADER.unpack_from(data)
    payload = data[COMPRESSED_DEPTH_HEADER.size :]
    if codec == "png":
        q, _ = imdecode(bytes(payload), cv2.IMREAD_UNCHANGED)
        if q is None or q.dtype != np.uint16 or q.ndim != 2:
            raise ValueError("compressedDepth PNG payload is not a 16-bit single-channel image")
    elif codec == "rvl":
        cols, rows = struct.unpack_from("<II", payload)
        q = rvl_decode(payload[8:], cols * rows).reshape(rows, cols)
    else:
        raise unsupported(f"{encoding}; compressedDepth {codec}")
    if encoding in ("16UC1", "mono16"):
        return q.astype(np.float32) / np.float32(1000.0)
    if encoding == "32FC1":
        depth = np.zeros(q.shape, np.float32)
        valid = q != 0
        depth[valid] = a / (q[valid].astype(np.float32) - np.float32(b))
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        return depth
    raise unsupported(f"{encoding}; compressedDepth {codec}")


def rvl_decode(stream: bytes, num_pixels: int) -> np.ndarray:
    """Decode an RVL bit stream (Wilson 2017) into `num_pixels` uint16 values.

    The stream is little-endian 32-bit words read as nibbles from the most significant one down. Each
    variable-length integer uses 3 bits per nibble, low group first, top bit = "more follows". The
    integers form runs: zero count, non-zero count, then that many zig-zag deltas from the previous
    non-zero value.
    """
    words = np.frombuffer(stream[: len(stream) // 4 * 4], dtype="<u4")
    shifts = np.arange(28, -1, -4, dtype=np.uint32)
    nibbles = ((words[:, None] >> shifts[None, :]) & 0xF).astype(np.int64).ravel()
    ends = np.flatnonzero((nibbles & 8) == 0)  # last nibble of each integer
    starts = np.concatenate([[0], ends[:-1] + 1])
    used = int(ends[-1]) + 1 if len(ends) else 0  # nibbles after the last complete integer are padding
    position = np.arange(used) - np.repeat(starts, ends - starts + 1)
    values = (
        np.add.reduceat((nibbles[:used] & 7) << (3 * position), starts) if used else np.zeros(0, np.int64)
    )

    is_delta = np.zeros(len(values), dtype=bool)
    is_nonzero = np.zeros(num_pixels, dtype=bool)
    i = pixel = 0
    while pixel < num_pixels:
        if i + 1 >= len(values):
            raise ValueError("RVL stream ends before the image is complete")
        zeros, count = int(values[i]), int(values[i + 1])
        pixel += zeros
        if pixel + count > num_pixels or i + 2 + count > len(values):
            raise ValueError("RVL stream describes more pixels than the image has")
        is_delta[i + 2 : i + 2 + count] = True
        is_nonzero[pixel : pixel + count] = True
        pixel += count
        i += 2 + count
    zigzag = values[is_delta]
    deltas = (zigzag >> 1) ^ -(zigzag & 1)
    out = np.zeros(num_pixels, dtype=np.uint16)
    out[is_nonzero] = (np.cumsum(deltas) & 0xFFFF).astype(np.uint16)
    return out


# --- message fields (ROS 2 and Foxglove messages alike) ----------------------------------------


@dataclass(frozen=True)
class CameraModel:
    """One calibration (CameraInfo or CameraCalibration), hashable so equal ones deduplicate."""

    frame_id: str
    width: int
    height: int
    K: tuple[float, ...]
    D: tuple[float, ...]
    model: str
    P: tuple[float, ...]
    binning: tuple[int, int] = (0, 0)
    roi: tuple[int, int, int, int] = (0, 0, 0, 0)  # x_offset, y_offset, width, height

    def matrix(self, which: str, size: tuple[int, int]) -> np.ndarray:
        """K ("K") or P's left 3×3 ("P") for an image of `size` (W, H): ROI, binning, then scaling."""
        M = np.array(self.K, dtype=np.float64).reshape(3, 3)
        if which == "P" and len(self.P) == 12 and self.P[0] > 0:
            M = np.array(self.P, dtype=np.float64).reshape(3, 4)[:, :3].copy()
        w, h = self.width, self.height
        if self.roi[2] > 0 and self.roi[3] > 0:
            M[0, 2] -= self.roi[0]
            M[1, 2] -= self.roi[1]
            w, h = self.roi[2], self.roi[3]
        bx, by = max(self.binning[0], 1), max(self.binning[1], 1)
        M[0, [0, 2]] /= bx
        M[1, [1, 2]] /= by
        w, h = w // bx, h // by
        if w > 0 and h > 0 and (w, h) != tuple(size):
            M = scale_intrinsics(M, (w, h), size)
        return M

    @property
    def distorted(self) -> bool:
        return any(abs(d) > 0 for d in self.D)


def cdr_header(data: bytes) -> tuple[int, str]:
    """(stamp ns, frame_id) of a CDR message that starts with std_msgs/Header (or foxglove_msgs time +
    frame_id), without decoding the rest."""
    order = "<" if data[1] & 1 else ">"
    sec, nanosec, n = struct.unpack_from(order + "iII", data, 4)
    return sec * 1_000_000_000 + nanosec, data[16 : 16 + max(n - 1, 0)].decode("utf-8", "replace")


def stamp_ns(msg) -> int:
    """Header stamp (ROS) or timestamp (Foxglove) in ns."""
    header = getattr(msg, "header", None)
    t = header.stamp if header is not None else msg.timestamp
    if hasattr(t, "nanosec"):
        return int(t.sec) * 1_000_000_000 + int(t.nanosec)
    return int(t.seconds) * 1_000_000_000 + int(t.nanos)


def frame_id_of(msg) -> str:
    """The message's frame id, without a leading '/'."""
    header = getattr(msg, "header", None)
    return clean_frame(header.frame_id if header is not None else msg.frame_id)


def first_field(msg, *names, default=None):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    return default


def camera_model(msg) -> CameraModel:
    """CameraModel of a sensor_msgs/CameraInfo or foxglove CameraCalibration."""
    roi = getattr(msg, "roi", None)
    return CameraModel(
        frame_id=frame_id_of(msg),
        width=int(msg.width),
        height=int(msg.height),
        K=tuple(map(float, first_field(msg, "k", "K"))),
        D=tuple(map(float, first_field(msg, "d", "D", default=()))),
        model=str(msg.distortion_model),
        P=tuple(map(float, first_field(msg, "p", "P", default=()))),
        binning=(int(getattr(msg, "binning_x", 0)), int(getattr(msg, "binning_y", 0))),
        roi=(int(roi.x_offset), int(roi.y_offset), int(roi.width), int(roi.height)) if roi else (0, 0, 0, 0),
    )


def decode_image(msg):
    """("color"|"depth", pixels) of an Image/RawImage/CompressedImage message."""
    if hasattr(msg, "format"):
        return decode_compressed(msg.format, msg.data)
    return decode_raw(
        msg.encoding,
        int(msg.width),
        int(msg.height),
        int(msg.step),
        msg.data,
        bool(getattr(msg, "is_bigendian", 0)),
    )


def transforms_of(msg) -> list[tuple[int, str, str, np.ndarray, np.ndarray]]:
    """(stamp, parent, child, translation, quaternion) of a TFMessage or FrameTransform(s)."""
    items = msg.transforms if hasattr(msg, "transforms") else [msg]
    out = []
    for tr in items:
        if hasattr(tr, "transform"):  # geometry_msgs/TransformStamped
            parent, t, q = tr.header.frame_id, tr.transform.translation, tr.transform.rotation
        else:
            parent, t, q = tr.parent_frame_id, tr.translation, tr.rotation
        out.append(
            (
                stamp_ns(tr),
                parent,
                tr.child_frame_id,
                np.array([t.x, t.y, t.z]),
                np.array([q.x, q.y, q.z, q.w]),
            )
        )
    return out


def pose_of(msg) -> tuple[int, str, str, np.ndarray]:
    """(stamp, parent frame, child frame or "", T_parent_child) of PoseStamped / Odometry / …Covariance."""
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    p, q = pose.position, pose.orientation
    T = make_transform([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
    return stamp_ns(msg), msg.header.frame_id, clean_frame(getattr(msg, "child_frame_id", "")), T


# --- messages ----------------------------------------------------------------------------------


class MessageDecoders:
    """ROS 2 (CDR) and protobuf message decoders for one file (schema ids are per file), cached per schema."""

    def __init__(self) -> None:
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        self._factories = (Ros2Decoders(), ProtobufDecoders())
        self._cache: dict[int, object] = {}

    def decode(self, schema, message_encoding: str, data: bytes):
        fn = self._cache.get(schema.id)
        if fn is None:
            fn = self._cache[schema.id] = self._decoder(schema, message_encoding)
        return fn(data)

    def _decoder(self, schema, message_encoding: str):
        """The schema's decoder; for a schema that does not parse, one that raises what the parser said
        (parsed once; the ROS 2 message parser prints its complaint to stderr, here it is captured)."""
        said = io.StringIO()
        try:
            with contextlib.redirect_stderr(said):
                fn = next(
                    (d for fac in self._factories if (d := fac.decoder_for(message_encoding, schema))), None
                )
        except Exception as err:  # noqa: BLE001 - a damaged schema is the file's fault: its messages are skipped
            words = " ".join(said.getvalue().split()) or f"{type(err).__name__}: {err}"
            fn = _refuse(ValueError(f"schema {schema.name} does not parse ({words[:160]})"))
        if fn is None:
            fn = _refuse(ValueError(f"no decoder for {schema.name} ({message_encoding})"))
        return fn


def _refuse(err: Exception):
    def decode(data: bytes):
        raise err

    return decode
