"""Scan folders on disk: the pieces every folder layout shares (paths, text files, images, frame indexing,
meshes).

Every layout indexes its frames in one pass without reading pixels (only the first frame is probed for
its size), skips frames with a missing file or an invalid pose (one warning line says how many and which),
and reads pixels lazily: colour RGB uint8 resized to the depth resolution, depth float32 metres, 0 invalid.
An image that cannot be decoded at read time raises `FrameReadError`, which `Scan` iteration skips.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from loaders.codec import imread
from loaders.codec import reason as decode_reason
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, GroundTruth, Mesh, Scan

log = logging.getLogger("search3d_rec")

IMAGE_EXTS = (".jpg", ".jpeg", ".png")
DEFAULT_FPS = 30.0  # stamps are synthesised at this rate for layouts that store none
# Per-vertex ground truth as the scan-folder exporter writes it (`<name>_gt.npz`).
GT_ARRAYS = ("object_instance", "part_instance", "object_class", "part_class", "material", "color_name")
GT_LABELS = ("object_labels", "part_labels", "material_labels", "color_labels")


# ---------------------------------------------------------------------------------------------- paths


def as_dir(uri: str) -> Path | None:
    """The folder a URI names, or None when it is not an existing folder."""
    if "://" in uri or (":" in uri and not Path(uri).exists()):
        return None
    path = Path(uri)
    return path if path.is_dir() else None


def files_by_id(folder: Path, exts: Iterable[str]) -> dict[int, Path]:
    """`<int>.<ext>` files of a folder keyed by their integer id (ScanNet-style unpadded names)."""
    exts = tuple(e.lower() for e in exts)
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for path in folder.iterdir():
        if path.suffix.lower() in exts and path.stem.isdigit():
            out.setdefault(int(path.stem), path)
    return out


def require_paths(folder: Path, layout: str, names: Iterable[str]) -> None:
    """An InputError naming what is missing when `folder` lacks the files/folders a layout needs."""
    missing = [n for n in names if not (folder / n).exists()]
    if missing:
        raise InputError(f"{folder} is not a {layout} folder: {', '.join(missing)} missing")


def single_file(folder: Path, pattern: str) -> Path | None:
    """The one file matching a glob pattern, or None when there are none or several."""
    found = sorted(folder.glob(pattern))
    return found[0] if len(found) == 1 else None


# ---------------------------------------------------------------------------------------------- text files


def read_matrix(path: Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray | None:
    """A whitespace-separated numeric matrix (e.g. a 4×4 pose), or None when the file does not parse."""
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (OSError, ValueError):
        return None
    if values.size != shape[0] * shape[1]:
        return None
    return values.reshape(shape)


def read_key_values(path: Path) -> dict[str, str]:
    """`key = value` lines (ScanNet `<scan>.txt`, 3RScan `_info.txt`)."""
    out: dict[str, str] = {}
    for line in path.read_text().splitlines():
        if "=" in line:
            key, value = line.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def parse_numbers(value, count: int, what: str) -> tuple[float, ...]:
    """A tuple of `count` numbers from a sequence or a "a,b" / "axb" string (options may come from a CLI)."""
    if isinstance(value, str):
        value = re.split(r"[,x\s]+", value.strip("()[] "))
    try:
        numbers = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        numbers = ()
    if len(numbers) != count:
        raise InputError(f"{what} must be {count} numbers, got {value!r}")
    return numbers


def K_from_4x4(M: np.ndarray) -> np.ndarray:
    """The 3×3 pinhole K in the top-left of a 4×4 intrinsic matrix."""
    K = np.array(M, dtype=np.float64)[:3, :3].copy()
    K[2] = (0.0, 0.0, 1.0)
    return K


def K_from_values(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------- images


def probe_size(paths: Iterable[Path], tries: int = 20) -> tuple[int, int]:
    """(width, height) of the first image among `paths` that decodes (only a few are tried)."""
    import cv2

    first, first_said = None, ""
    for k, path in enumerate(paths):
        if k >= tries:
            break
        img, said = imread(path, cv2.IMREAD_UNCHANGED)
        if first is None:
            first, first_said = path, said
        if img is not None:
            return int(img.shape[1]), int(img.shape[0])
    if first is None:
        raise InputError("no image to read the frame size from; check the folder layout")
    said = f" ({first_said[:80]})" if first_said else ""
    raise InputError(
        f"cannot decode {first}{said} nor the next images; check that the files are valid images"
    )


def read_color(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Colour image as RGB uint8 at `size` (W, H), resized with area interpolation when needed."""
    import cv2

    img, said = imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise FrameReadError(decode_reason(path.name, "colour image", said))
    if (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth(path: Path, scale: float, size: tuple[int, int]) -> np.ndarray:
    """Depth image (raw units / `scale` → metres, 0 invalid) as float32 at `size`, nearest resize."""
    import cv2

    raw, said = imread(path, cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise FrameReadError(
            decode_reason(path.name, "depth image", said)
            + ("" if raw is None else " as a single-channel image")
        )
    if raw.dtype == np.uint8:
        raise FrameReadError(
            f"depth image {path.name} is 8-bit; depth must be 16-bit (millimetres) or 32-bit float"
        )
    depth = raw.astype(np.float32) / np.float32(scale)
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    if (depth.shape[1], depth.shape[0]) != tuple(size):
        depth = cv2.resize(depth, tuple(size), interpolation=cv2.INTER_NEAREST)
    return depth


@dataclass
class FolderReader:
    """`read_pixels` for folder layouts: frame name → (colour path, depth path)."""

    paths: dict[str, tuple[Path, Path]]
    depth_scale: float

    def __call__(self, info: FrameInfo) -> tuple[np.ndarray, np.ndarray]:
        try:
            color_path, depth_path = self.paths[info.name]
        except KeyError:
            raise FrameReadError(f"frame {info.name!r} is not part of this folder") from None
        size = (info.width, info.height)
        return read_color(color_path, size), read_depth(depth_path, self.depth_scale, size)


# ---------------------------------------------------------------------------------------------- indexing


@dataclass
class Skips:
    """Frames left out while indexing, grouped by reason, reported in one warning line."""

    reasons: dict[str, list[str]] = field(default_factory=dict)

    def add(self, reason: str, name: str) -> None:
        self.reasons.setdefault(reason, []).append(name)

    @property
    def count(self) -> int:
        return sum(len(v) for v in self.reasons.values())

    def messages(self) -> list[str]:
        return [f"frame {name}: {reason}" for reason, names in self.reasons.items() for name in names]

    def summary(self) -> str:
        parts = []
        for reason, names in self.reasons.items():
            shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
            parts.append(f"{len(names)} {reason} ({shown})")
        return "; ".join(parts)

    def report(self, layout: str, folder: Path, kept: int) -> None:
        if self.count:
            log.warning(
                "%s %s: skipped %d of %d frame(s): %s",
                layout,
                folder.name,
                self.count,
                self.count + kept,
                self.summary(),
            )


def select(ids: list, stride: int = 1, max_frames: int | None = None) -> list:
    """Every `stride`-th candidate id (before validity checks; `max_frames` is applied by the caller)."""
    try:
        stride = int(stride)
        count = None if max_frames is None else int(max_frames)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"stride and max_frames must be whole numbers, got {stride!r} and {max_frames!r}") from None
    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}")
    if count is not None and count < 1:
        raise InputError(f"max_frames must be >= 1, got {max_frames}")
    return ids[::stride]


def synthetic_stamp(frame_id: int, fps: float) -> int:
    """Nanosecond stamp for a layout without timestamps: frame id at `fps`."""
    if not float(fps) > 0:
        raise InputError(f"fps must be a positive number of frames per second, got {fps!r}")
    return int(round(frame_id * 1e9 / float(fps)))


def require_frames(infos: list, layout: str, folder: Path, skips: Skips) -> None:
    """A folder with no usable frame is an InputError that says why."""
    if infos:
        return
    why = skips.summary() if skips.count else "no frame files were found"
    raise InputError(f"{layout} folder {folder} has no usable frame: {why}")


# ---------------------------------------------------------------------------------------------- meshes


def folder_scan(
    name: str, source: str, infos: list[FrameInfo], reader: FolderReader, skips: Skips, **fields
) -> Scan:
    """The `Scan` of a folder layout, with the frames skipped while indexing recorded on it."""
    scan = Scan(name, source, infos, reader, **fields)
    scan.skipped_frames.extend(skips.messages())
    return scan


def read_mesh(path: Path) -> Mesh:
    """A triangle mesh in file vertex order (no merging: ground-truth files index these vertices)."""
    if path.suffix.lower() == ".obj":
        return _load_obj(path)
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False, print_progress=False)
    vertices = np.asarray(m.vertices)
    if vertices.size == 0:
        raise InputError(f"mesh {path} has no vertices; check the file or remove it from the folder")
    colors = None
    if m.has_vertex_colors():
        colors = np.clip(np.round(np.asarray(m.vertex_colors) * 255.0), 0, 255).astype(np.uint8)
    return Mesh(vertices, np.asarray(m.triangles), colors)


_OBJ_V = re.compile(r"^v\s")
_OBJ_F = re.compile(r"^f\s")


def _load_obj(path: Path) -> Mesh:
    """Wavefront OBJ: `v x y z [r g b]` and polygon `f` lines (fan-triangulated), vertex order kept."""
    vertices, colors, faces = [], [], []
    with path.open() as fh:
        for line in fh:
            if _OBJ_V.match(line):
                vals = [float(x) for x in line.split()[1:]]
                vertices.append(vals[:3])
                colors.append(vals[3:6] if len(vals) >= 6 else None)
            elif _OBJ_F.match(line):
                idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
                idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]
                faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    if not vertices:
        raise InputError(f"mesh {path} has no vertices; check the file or remove it from the folder")
    rgb = None
    if all(c is not None for c in colors):
        c = np.array(colors, dtype=np.float64)
        rgb = np.clip(np.round(c * 255.0 if c.max() <= 1.0 else c), 0, 255).astype(np.uint8)
    return Mesh(np.array(vertices), np.array(faces, dtype=np.int64).reshape(-1, 3), rgb)


# ---------------------------------------------------------------------------------------------- beside a scene


def find_mesh(folder: Path, preferred: str) -> Mesh | None:
    """`preferred` in `folder`, else the folder's only `*.ply`, read in file vertex order; None without one."""
    path = folder / preferred
    if not path.is_file():
        path = single_file(folder, "*.ply")
    return read_mesh(path) if path is not None else None


def read_gt(folder: Path, mesh: Mesh, scene: str | None = None) -> GroundTruth | None:
    """`<name>_gt.npz` (as written by the exporter) when there is exactly one and it fits the mesh, else
    ScanNet's own annotation of `scene` (`read_scannet_gt`) when it lies in the folder."""
    path = single_file(folder, "*_gt.npz")
    if path is None:
        return read_scannet_gt(folder, scene or folder.name, mesh)
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in GT_ARRAYS + GT_LABELS if k not in z]
        if missing:
            raise InputError(f"{path} lacks {', '.join(missing)}; re-export the scan")
        arrays = {k: z[k].astype(np.int32) for k in GT_ARRAYS}
        labels = {k: [str(s) for s in z[k].tolist()] for k in GT_LABELS}
    if any(a.shape != (mesh.num_vertices,) for a in arrays.values()):
        raise InputError(
            f"{path} does not have one entry per mesh vertex ({mesh.num_vertices}); re-export the scan"
        )
    return GroundTruth(**arrays, **labels)


SCANNET_STRUCTURE = ("wall", "floor", "ceiling")


def read_scannet_gt(folder: Path, scene: str, mesh: Mesh) -> GroundTruth | None:
    """ScanNet's object annotation of `<scene>_vh_clean_2.ply`: `<scene>_vh_clean_2.0.010000.segs.json`
    (`segIndices`, one segment id per vertex) and `<scene>.aggregation.json` (or `_vh_clean.aggregation.json`;
    `segGroups` of `objectId`, `label`, `segments`). Objects are the groups (walls, floors and ceilings keep
    their class but belong to no object); ScanNet has no parts, materials or colours (all −1)."""
    import json

    segs_path = folder / f"{scene}_vh_clean_2.0.010000.segs.json"
    agg_path = next((p for p in (folder / f"{scene}.aggregation.json", folder / f"{scene}_vh_clean.aggregation.json")
                     if p.is_file()), None)
    if not segs_path.is_file() or agg_path is None:
        return None
    try:
        seg = np.asarray(json.loads(segs_path.read_text())["segIndices"], dtype=np.int64)
        groups = json.loads(agg_path.read_text())["segGroups"]
        entries = [(int(g.get("objectId", g.get("id"))), str(g["label"]), [int(s) for s in g["segments"]])
                   for g in groups]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"cannot read ScanNet's annotation {segs_path.name} / {agg_path.name} ({err})") from None
    if seg.shape != (mesh.num_vertices,):
        raise InputError(
            f"{segs_path.name} has {seg.size} entries but the mesh has {mesh.num_vertices} vertices; "
            "they are not of the same scan"
        )
    labels = sorted({label for _, label, _ in entries})
    index = {label: k for k, label in enumerate(labels)}
    ids, inverse = np.unique(seg, return_inverse=True)
    seg_object = np.full(ids.size, -1, np.int32)
    seg_class = np.full(ids.size, -1, np.int32)
    position = {int(v): k for k, v in enumerate(ids)}
    for object_id, label, segments in entries:
        for s in segments:
            k = position.get(s)
            if k is None:
                continue
            seg_class[k] = index[label]
            seg_object[k] = -1 if label.lower() in SCANNET_STRUCTURE else object_id
    none = np.full(mesh.num_vertices, -1, np.int32)
    return GroundTruth(
        seg_object[inverse], none.copy(), seg_class[inverse], none.copy(), none.copy(), none.copy(),
        object_labels=labels, part_labels=[], material_labels=[], color_labels=[],
    )
