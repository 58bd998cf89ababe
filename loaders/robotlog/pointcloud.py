"""sensor_msgs/PointCloud2 → numpy: points (and per-point times when the driver records them)."""

from __future__ import annotations

import numpy as np

# --- point clouds ------------------------------------------------------------------------------

_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
POINT_TIME_FIELDS = ("t", "time", "timestamp", "time_stamp", "offset_time")  # per-point times, by driver


def _field_dtype(msg, names: list[str]) -> np.dtype:
    """Structured dtype of one point holding the named fields at their offsets (itemsize point_step)."""
    order = ">" if msg.is_bigendian else "<"
    fields = {f.name: f for f in msg.fields}
    formats = []
    for name in names:
        code = _POINTFIELD_DTYPES.get(int(fields[name].datatype))
        if code is None:
            raise ValueError(f"PointCloud2 field {name!r} has unknown datatype {fields[name].datatype}")
        if int(fields[name].offset) + np.dtype(code).itemsize > int(msg.point_step):
            raise ValueError(
                f"PointCloud2 field {name!r} (offset {fields[name].offset}) overruns point_step {msg.point_step}"
            )
        formats.append(order + code)
    return np.dtype(
        {
            "names": names,
            "formats": formats,
            "offsets": [int(fields[n].offset) for n in names],
            "itemsize": int(msg.point_step),
        }
    )


def pointcloud2_arrays(msg, names: list[str]) -> dict[str, np.ndarray]:
    """The named fields of every point of a sensor_msgs/PointCloud2 (rows of `row_step` bytes, points of
    `point_step` bytes, fields at their offsets, either byte order), as float64 arrays."""
    missing = [n for n in names if n not in {f.name for f in msg.fields}]
    if missing:
        raise ValueError(f"PointCloud2 has no {', '.join(missing)} field(s)")
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if width * point_step > row_step:
        raise ValueError(f"PointCloud2 width {width} × point_step {point_step} exceeds row_step {row_step}")
    data = np.frombuffer(msg.data, np.uint8)
    if len(data) < height * row_step:
        raise ValueError(f"PointCloud2 data has {len(data)} bytes, expected {height} × {row_step}")
    rows = data[: height * row_step].reshape(height, row_step)[:, : width * point_step]
    points = np.ascontiguousarray(rows).view(_field_dtype(msg, names)).ravel()
    return {n: points[n].astype(np.float64) for n in names}


def pointcloud2_points(msg) -> tuple[np.ndarray, np.ndarray | None]:
    """((N, 3) float64 x, y, z; per-point times or None) of a PointCloud2, points with a non-finite
    coordinate dropped (NaN marks missing returns in clouds that are not dense)."""
    names = ["x", "y", "z"]
    time_field = next((n for n in POINT_TIME_FIELDS if n in {f.name for f in msg.fields}), None)
    arrays = pointcloud2_arrays(msg, names + ([time_field] if time_field else []))
    xyz = np.stack([arrays[n] for n in names], axis=1)
    keep = np.isfinite(xyz).all(axis=1)
    times = arrays[time_field][keep] if time_field else None
    return xyz[keep], times


def pointcloud2_xyz(msg) -> np.ndarray:
    """(N, 3) float32 x, y, z of a sensor_msgs/PointCloud2, non-finite points dropped."""
    return pointcloud2_points(msg)[0].astype(np.float32)
