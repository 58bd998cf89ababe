"""One pass over a Rerun recording (`.rrd`) with Rerun's own chunk reader (`rerun.chunk.RrdReader`): per
entity the rows of the archetypes a camera is made of — Transform3D, Pinhole, Image / EncodedImage,
DepthImage / EncodedDepthImage — with their times on every timeline. Transforms, calibrations and image
formats are kept (they are small); image pixels only as a position (chunk number, row), read on demand.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from search3d_rec.errors import InputError

MAGIC = b"RRF2"
SKIP_TIMELINES = ("log_time", "log_tick")
COLOR_ARCHETYPES = ("Image", "EncodedImage")
DEPTH_ARCHETYPES = ("DepthImage", "EncodedDepthImage")
SMALL = {  # archetype → components kept in the index
    "Transform3D": ("translation", "quaternion", "rotation_axis_angle", "mat3x3", "scale", "relation"),
    "Pinhole": ("image_from_camera", "resolution", "camera_xyz"),
    "Image": ("format",),
    "EncodedImage": ("media_type",),
    "DepthImage": ("format", "meter"),
    "EncodedDepthImage": ("media_type", "meter"),
}


@dataclass
class Row:
    """One row of one archetype on one entity: its times (timeline → int; empty when static), the small
    components' values, and where the row is (chunk number in the stream, row in the chunk)."""

    times: dict[str, int]
    values: dict[str, object]
    chunk: int
    row: int

    @property
    def static(self) -> bool:
        return not self.times


@dataclass
class RrdIndex:
    path: Path
    application_id: str = ""
    recording_id: str = ""
    rows: dict[tuple[str, str], list[Row]] = field(default_factory=dict)  # (entity, archetype) → rows
    timelines: dict[str, str] = field(default_factory=dict)  # name → "sequence" | "duration" | "timestamp"
    chunks: int = 0
    damage: str = ""  # why the stream ended early (the rows before it are kept)

    def entities(self, archetype: str) -> list[str]:
        return sorted({e for e, a in self.rows if a == archetype})

    def get(self, entity: str, archetype: str) -> list[Row]:
        return self.rows.get((entity, archetype), [])


def detect(path: str) -> bool:
    p = Path(path)
    if not p.is_file():
        return False
    if p.suffix.lower() == ".rrd":
        return True
    try:
        with open(p, "rb") as f:
            return f.read(4) == MAGIC
    except OSError:
        return False


def _kind(arrow_type) -> str:
    import pyarrow as pa

    if pa.types.is_duration(arrow_type):
        return "duration"
    if pa.types.is_timestamp(arrow_type):
        return "timestamp"
    return "sequence"


def build_index(path: Path) -> RrdIndex:
    """The one pass (see the module docstring); InputError when Rerun cannot read the file."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings(record=True) as said:  # the SDK's warnings become the damage note
            warnings.simplefilter("always")
            reader = RrdReader(str(path))
            recordings = reader.recordings()
            stream = reader.stream()
    except Exception as err:  # the SDK's own words: not an rrd, a newer/older format, cut off
        raise InputError(
            f"Rerun {_sdk()} cannot read {path.name} ({_said(err, path)}): the recording is cut "
            "off or damaged, or from another Rerun version (`rerun rrd verify` / `rerun rrd migrate` say which)"
        ) from None
    index = RrdIndex(path)
    if any("footer" in str(w.message) for w in said):
        index.damage = "no footer (the recording was not closed, or its end is cut off); every complete message was read"
    if recordings:
        index.application_id, index.recording_id = recordings[0].application_id, recordings[0].recording_id
    try:
        for number, chunk in enumerate(stream):
            index.chunks = number + 1
            batch = chunk.to_record_batch()
            names = batch.schema.names
            times = {}
            for t in chunk.timeline_names:
                if t in SKIP_TIMELINES or t not in names:
                    continue
                column = batch.column(t)
                index.timelines.setdefault(t, _kind(column.type))
                times[t] = column.cast(pa.int64()).to_pylist()
            for archetype, wanted in SMALL.items():
                present = [c for c in wanted if f"{archetype}:{c}" in names]
                if not present and not any(n.startswith(f"{archetype}:") for n in names):
                    continue
                values = {c: batch.column(f"{archetype}:{c}").to_pylist() for c in present}
                rows = index.rows.setdefault((chunk.entity_path, archetype), [])
                for r in range(batch.num_rows):
                    row_times = {t: v[r] for t, v in times.items() if v[r] is not None}
                    if not chunk.is_static and not row_times:
                        continue  # only on log_time / log_tick
                    rows.append(Row(row_times, {c: _first(v[r]) for c, v in values.items()}, number, r))
    except Exception as err:
        if not index.rows:
            raise InputError(
                f"{path.name} could not be read by Rerun ({_said(err, path)}); the recording is "
                "damaged or cut off — `rerun rrd verify` says more"
            ) from None
        index.damage += ("; " if index.damage else "") + f"the stream ends after {index.chunks} chunk(s): {_said(err, path)}"
    return index


def _said(err: Exception, path: Path) -> str:
    """The SDK's error, on one line, without the machine's path."""
    text = " ".join(str(err).split()).replace(str(path), path.name).replace(f" at {path.name}", "")
    return text[:140]


def _first(value):
    """A component cell is a list of instances; the tool's archetypes have one."""
    if isinstance(value, list) and len(value) == 1:
        return value[0]
    return value


def _sdk() -> str:
    import rerun

    return rerun.__version__


def index_for(path: str) -> RrdIndex:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{path} does not exist; pass a Rerun .rrd recording")
    st = p.stat()
    return _cached(str(p.resolve()), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=4)
def _cached(path: str, size: int, mtime: int) -> RrdIndex:
    return build_index(Path(path))
