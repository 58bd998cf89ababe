"""The versioned `.s3d` scene file: everything a query needs, no images.

Layout: a zip archive holding `header.json` (first) and one `.npy` array per entry.

    header.json           {"format": "search3d-rec scene", "version": 2, "encoder": {"name", "dim"},
                           "num_objects", "params", "hierarchy_params", "provenance", "arrays": [...]}
    vertices.npy          (N, 3) float32        colors.npy (N, 3) uint8 (optional)
    faces.npy             (F, 3) int32
    object_ids.npy        (N,) int32            segment_ids.npy (N,) int32
    segment_ids_raw.npy   (N,) int32 segment ids before the small-segment clean-up (optional)
    segment_object.npy    (S,) int32            object_scores.npy (M,) float32 (optional)
    object_features.npy   (M, D) float16        segment_features.npy (S, D) float16 (optional)
    merges_int.npy        (K, 6) int64 step, object_id, a, b, size_a, size_b          (optional)
    merges_float.npy      (K, 8) float64 distance, cosine, centroid_a xyz, centroid_b xyz
    object_view_frame.npy (M,) int64 input frame index of each object's best view, -1 none   (v2, optional)
    object_view_time.npy  (M,) int64 that frame's sensor timestamp (ns)                      (v2, optional)
    segment_view_frame.npy, segment_view_time.npy  (S,) int64 the same per segment           (v2, optional)

Version 2 added the best views; version 1 files read as before (`SceneFile.views` is None).

Features are float16 on disk and float32, re-normalised, in memory. Files are written to a temporary
name in the target folder and renamed into place, so a reader never sees a partial file.
"""

from __future__ import annotations

import copy
import io
import json
import os
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from search3d_rec import __version__
from search3d_rec.arrays import normalize_rows
from search3d_rec.atomic import atomic_output
from search3d_rec.best_views import BestViews
from search3d_rec.errors import InputError
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.jsonable import to_jsonable
from search3d_rec.scan import Mesh
from search3d_rec.segment_features.merging import MergeRecord

FORMAT_NAME = "search3d-rec scene"
FORMAT_VERSION = 2  # 2: best view frame + sensor time per object and segment
HEADER = "header.json"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed entry times: same content, same bytes


@dataclass
class SceneFile:
    """A loaded scene file: mesh, hierarchy with features, the encoder it was built with, parameters."""

    mesh: Mesh
    hierarchy: Hierarchy
    encoder_name: str
    encoder_dim: int
    params: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    merges: list[MergeRecord] | None = None
    path: str = ""
    format_version: int = FORMAT_VERSION
    views: BestViews | None = None  # None for files written before version 2


def _to_json(header: dict) -> bytes:
    try:
        return json.dumps(to_jsonable(header), indent=1, sort_keys=True).encode()
    except (TypeError, ValueError) as err:
        raise InputError(f"scene parameters cannot be saved ({err}); pass plain numbers, strings, lists, dicts") from None


def _merge_arrays(merges: list[MergeRecord]) -> dict[str, np.ndarray]:
    ints = np.array([[m.step, m.object_id, m.a, m.b, m.size_a, m.size_b] for m in merges], np.int64)
    floats = np.array(
        [[m.distance, m.cosine, *np.asarray(m.centroid_a, float), *np.asarray(m.centroid_b, float)] for m in merges],
        np.float64,
    )
    return {"merges_int": ints.reshape(-1, 6), "merges_float": floats.reshape(-1, 8)}


def _merge_records(ints: np.ndarray, floats: np.ndarray) -> list[MergeRecord]:
    return [
        MergeRecord(int(i[0]), int(i[1]), int(i[2]), int(i[3]), float(f[0]), float(f[1]), int(i[4]), int(i[5]),
                    f[2:5].copy(), f[5:8].copy())
        for i, f in zip(ints, floats, strict=True)
    ]


def _check_shapes(arrays: dict[str, np.ndarray], num_objects: int, dim: int) -> str | None:
    """What is inconsistent about a set of scene arrays, or None."""
    n = arrays["vertices"].shape[0]
    s = arrays["segment_object"].shape[0]
    want = {"vertices": (n, 3), "faces": (arrays["faces"].shape[0], 3), "object_ids": (n,), "segment_ids": (n,),
            "segment_ids_raw": (n,),
            "colors": (n, 3), "object_scores": (num_objects,), "object_features": (num_objects, dim),
            "segment_features": (s, dim), "object_view_frame": (num_objects,), "object_view_time": (num_objects,),
            "segment_view_frame": (s,), "segment_view_time": (s,)}
    for name, shape in want.items():
        if name in arrays and arrays[name].shape != shape:
            return f"{name} has shape {arrays[name].shape}, expected {shape}"
    view_names = ("object_view_frame", "object_view_time", "segment_view_frame", "segment_view_time")
    if any(k in arrays for k in view_names) and not all(k in arrays for k in view_names):
        return "best-view arrays are incomplete"
    if "merges_int" in arrays and arrays["merges_int"].shape[0] != arrays["merges_float"].shape[0]:
        return "merge log arrays differ in length"
    if arrays["faces"].size and (arrays["faces"].min() < 0 or arrays["faces"].max() >= n):
        return "faces index missing vertices"
    if s and (arrays["segment_object"].min() < 0 or arrays["segment_object"].max() >= num_objects):
        return "segment_object names missing objects"
    if n and arrays["segment_ids"].max(initial=-1) >= s:
        return "segment_ids name missing segments"
    return None


def save_scene(
    path: str | os.PathLike,
    mesh: Mesh,
    hierarchy: Hierarchy,
    encoder_name: str,
    encoder_dim: int,
    params: dict,
    provenance: dict,
    merges: list[MergeRecord] | None = None,
    views: BestViews | None = None,
) -> None:
    """Write a scene file atomically (`atomic_output`: temporary name in the same folder, then renamed)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder {path.parent} does not exist; create it or choose another --scene-out")
    h = hierarchy
    arrays: dict[str, np.ndarray] = {
        "vertices": np.asarray(mesh.vertices, np.float32),
        "faces": np.asarray(mesh.faces, np.int32).reshape(-1, 3),
        "object_ids": np.asarray(h.object_ids, np.int32),
        "segment_ids": np.asarray(h.segment_ids, np.int32),
        "segment_object": np.asarray(h.segment_object, np.int32),
    }
    if mesh.colors is not None:
        arrays["colors"] = np.asarray(mesh.colors, np.uint8)
    if getattr(h, "segment_ids_raw", None) is not None:
        arrays["segment_ids_raw"] = np.asarray(h.segment_ids_raw, np.int32)
    if h.object_scores is not None:
        arrays["object_scores"] = np.asarray(h.object_scores, np.float32)
    if h.object_features is not None:
        arrays["object_features"] = normalize_rows(h.object_features, np.float16)
    if h.segment_features is not None:
        arrays["segment_features"] = normalize_rows(h.segment_features, np.float16)
    if merges:
        arrays.update(_merge_arrays(merges))
    if views is not None:
        arrays.update({k: np.asarray(v, np.int64) for k, v in views.arrays().items()})
    problem = _check_shapes(arrays, int(h.num_objects), int(encoder_dim))
    if problem:
        raise InputError(f"{path}: cannot save an inconsistent scene: {problem}")

    prov = {"tool_version": __version__, "written_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    prov.update(provenance or {})
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "encoder": {"name": str(encoder_name), "dim": int(encoder_dim)},
        "num_objects": int(h.num_objects),
        "params": params or {},
        "provenance": prov,
        "arrays": sorted(arrays),
    }
    if h.params and h.params is not params and h.params != params:
        header["hierarchy_params"] = h.params
    header_bytes = _to_json(header)

    # a scene file is meant to be shared: readable by everyone, whatever the umask. Deflate level 1: a
    # ZipInfo entry ignores the archive's compresslevel, so each write names it (level 6 was 4× slower
    # for a few per cent of size)
    with atomic_output(path, permissions=0o644) as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(zipfile.ZipInfo(HEADER, _ZIP_TIME), header_bytes, zipfile.ZIP_DEFLATED, 1)
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            zf.writestr(zipfile.ZipInfo(f"{name}.npy", _ZIP_TIME), buf.getvalue(), zipfile.ZIP_DEFLATED, 1)


def _read_header(zf: zipfile.ZipFile, path: str) -> dict:
    if HEADER not in zf.namelist():
        raise InputError(f"{path}: not a search3d-rec scene file (no {HEADER}); write one with `run --scene-out`")
    header = json.loads(zf.read(HEADER))
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise InputError(f"{path}: not a search3d-rec scene file (format {header.get('format')!r})")
    version = header.get("version")
    if not isinstance(version, int) or version < 1:
        raise InputError(f"{path}: corrupt scene file (bad format version {version!r}); write it again")
    if version > FORMAT_VERSION:
        raise InputError(
            f"{path}: written by a newer search3d-rec (format v{version}); upgrade "
            f"(this one reads up to v{FORMAT_VERSION})"
        )
    return header


def _check_values(arrays: dict[str, np.ndarray]) -> str:
    """A problem with the numbers themselves (NaN features or vertices), or '' when they are usable."""
    for name in ("object_features", "segment_features", "vertices"):
        arr = arrays.get(name)
        if arr is None or arr.size == 0:
            continue
        bad = ~np.isfinite(arr.astype(np.float32))
        rows = int(bad.reshape(len(arr), -1).any(axis=1).sum())
        if name.endswith("features") and rows == len(arr):
            return f"all {rows} {name.replace('_', ' ')} are NaN or infinite"
        if rows and name == "vertices":
            return f"{rows} vertices are NaN or infinite"
        if rows:
            return f"{rows} of {len(arr)} {name.replace('_', ' ')} are NaN or infinite"
    return ""


def read_header(path: str | os.PathLike) -> dict:
    """Only the header of a scene file (cheap: no arrays are read); InputError when it is not one."""
    path = str(path)
    try:
        with zipfile.ZipFile(path) as zf:
            return _read_header(zf, path)
    except InputError:
        raise
    except (zipfile.BadZipFile, OSError, KeyError, ValueError) as err:
        raise InputError(f"{path}: not a search3d-rec scene file or corrupt ({type(err).__name__}: {err})") from None


def load_scene(path: str | os.PathLike) -> SceneFile:
    """Read a scene file; InputError naming the file when it is missing, foreign, corrupt or too new."""
    path = str(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: scene file not found; write one with `search3d-rec run INPUT --scene-out {path}`")
    try:
        with zipfile.ZipFile(path) as zf:
            header = _read_header(zf, path)
            arrays = {
                name: np.lib.format.read_array(io.BytesIO(zf.read(f"{name}.npy")), allow_pickle=False)
                for name in header["arrays"]
            }
        dim = int(header["encoder"]["dim"])
        num_objects = int(header["num_objects"])
        problem = _check_shapes(arrays, num_objects, dim)
    except InputError:
        raise
    except (zipfile.BadZipFile, OSError, KeyError, TypeError, ValueError, EOFError) as err:
        raise InputError(f"{path}: not a search3d-rec scene file or corrupt ({type(err).__name__}: {err})") from None
    problem = problem or _check_values(arrays)
    if problem:
        raise InputError(f"{path}: corrupt scene file: {problem}; write it again")

    mesh = Mesh(arrays["vertices"], arrays["faces"], arrays.get("colors"))
    params = header.get("params", {})
    hierarchy = Hierarchy(
        object_ids=arrays["object_ids"].astype(np.int32),
        segment_ids=arrays["segment_ids"].astype(np.int32),
        segment_object=arrays["segment_object"].astype(np.int32),
        num_objects=num_objects,
        object_scores=arrays["object_scores"].astype(np.float32) if "object_scores" in arrays else None,
        object_features=normalize_rows(arrays["object_features"]) if "object_features" in arrays else None,
        segment_features=normalize_rows(arrays["segment_features"]) if "segment_features" in arrays else None,
        params=copy.deepcopy(header.get("hierarchy_params", params)),
        segment_ids_raw=arrays["segment_ids_raw"].astype(np.int32) if "segment_ids_raw" in arrays else None,
    )
    merges = _merge_records(arrays["merges_int"], arrays["merges_float"]) if "merges_int" in arrays else None
    return SceneFile(mesh, hierarchy, header["encoder"]["name"], dim, params, header.get("provenance", {}),
                     merges, path, header["version"], BestViews.from_arrays(arrays))


def check_encoder(scene: SceneFile, encoder) -> None:
    """InputError when the query encoder is not the one the scene's features were built with."""
    if encoder.name != scene.encoder_name or int(encoder.dim) != scene.encoder_dim:
        raise InputError(
            f"{scene.path or 'scene'}: scene built with {scene.encoder_name} (dim {scene.encoder_dim}) but the "
            f"query encoder is {encoder.name} (dim {encoder.dim}); query with --encoder {scene.encoder_name}"
        )
