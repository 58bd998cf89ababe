"""Ground-truth readers for the benchmarks Search3D reports on, in their exact on-disk encodings.

| benchmark | file | per-vertex value |
|---|---|---|
| MultiScan OV-parts | `<scene>_obj_part_inst.txt` | `joint_id * 1000 + instance`, `joint_id = obj_id * 1000 + part_id` |
| MultiScan objects / parts | `<scene>_obj_inst.txt` / `<scene>_part_inst.txt` | `class_id * 1000 + instance` |
| ScanNet200 (Mask3D preprocessing) | `<scene>.txt` | `label_id * 1000 + instance + 1` |
| ScanNet++ subset | `<scene>_<objUUID>_<partUUID>.txt`, one per query | `1000 + k` (single class "segment" = 1) |
| 3RScan / 3DSSG materials | `objects.json` + `labels.instances.annotated.v2.ply` | object id → material attribute |

All values are ready for `evaluate.evaluate_instances` (which reads `value // 1000` as the class). Label
lists are read from files (JSON `{id: name}` or `id name` lines), because the benchmarks define them.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from search3d_rec.errors import InputError

SCANNETPP_SEGMENT_CLASS = 1


def read_vertex_ids(path: str | Path) -> np.ndarray:
    """One integer per line (the ScanNet/MultiScan GT text format)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"ground-truth file {path} not found")
    try:
        return np.loadtxt(path, dtype=np.int64, ndmin=1)
    except ValueError as err:
        raise InputError(f"{path}: expected one integer per line ({err})") from None


def read_label_table(path: str | Path) -> dict[int, str]:
    """Class id → name from a JSON object/list or from `id name` text lines."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"label table {path} not found")
    text = path.read_text()
    if path.suffix == ".json":
        data = json.loads(text)
        if isinstance(data, dict):
            return {int(k): str(v) for k, v in data.items()}
        return {int(row["id"]): str(row["name"]) for row in data}
    table = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        key, _, name = line.partition(" ")
        table[int(key)] = name.strip()
    return table


# --- MultiScan ------------------------------------------------------------------------------------

def decode_multiscan_ov_part(value: int) -> tuple[int, int, int]:
    """(object class id, part class id, instance) of one OV-part value, e.g. 121003002 → (121, 3, 2)."""
    joint, instance = divmod(int(value), 1000)
    obj, part = divmod(joint, 1000)
    return obj, part, instance


def encode_multiscan_ov_part(obj_id: int, part_id: int, instance: int) -> int:
    return (obj_id * 1000 + part_id) * 1000 + instance


def multiscan_query_text(object_name: str, part_name: str) -> str:
    """The benchmark's query for a joint class: object + part names, underscores as spaces."""
    return f"{object_name} {part_name}".replace("_", " ")


def read_multiscan_ov_parts(path: str | Path, num_vertices: int | None = None) -> np.ndarray:
    """Per-vertex OV-part GT (`joint_id * 1000 + instance`); checks the vertex count when given."""
    ids = read_vertex_ids(path)
    _check_count(ids, num_vertices, path)
    return ids


# --- ScanNet200 -----------------------------------------------------------------------------------

def read_scannet200_gt(path: str | Path, num_vertices: int | None = None) -> np.ndarray:
    """Per-vertex ScanNet200 GT as Mask3D writes it (`label_id * 1000 + instance + 1`; 0 = none)."""
    ids = read_vertex_ids(path)
    _check_count(ids, num_vertices, path)
    return ids


# --- ScanNet++ subset -----------------------------------------------------------------------------

def read_scannetpp_subset(gt_dir: str | Path, query_dict_path: str | Path, scene: str) -> list[dict]:
    """The scene's query annotations: [{annotation, object, part, query, gt}], one GT file each.

    `query_dict_path` is the benchmark's JSON mapping `<scene>_<objUUID>_<partUUID>` to
    [object name, part name]; each annotation's GT file is `<annotation>.txt` in `gt_dir`.
    """
    queries = json.loads(Path(query_dict_path).read_text())
    out = []
    for annotation, names in sorted(queries.items()):
        if not annotation.startswith(scene + "_"):
            continue
        obj, part = (names[0], names[1]) if isinstance(names, list | tuple) else (str(names), "")
        ids = read_vertex_ids(Path(gt_dir) / f"{annotation}.txt")
        if np.any((ids != 0) & (ids // 1000 != SCANNETPP_SEGMENT_CLASS)):
            raise InputError(f"{annotation}.txt: expected values 0 or 1001, 1002, … (class 'segment')")
        out.append({"annotation": annotation, "object": obj, "part": part,
                    "query": f"{part} of the {obj}".strip() if part else obj, "gt": ids})
    if not out:
        raise InputError(f"no annotation for scene {scene} in {query_dict_path}")
    return out


# --- 3RScan / 3DSSG materials ---------------------------------------------------------------------

def read_3dssg_materials(objects_json: str | Path, scan_id: str) -> dict[int, list[str]]:
    """Object id → its material attribute values for one scan of 3DSSG's `objects.json`."""
    data = json.loads(Path(objects_json).read_text())
    for scan in data.get("scans", []):
        if scan.get("scan") == scan_id:
            return {
                int(o["id"]): list((o.get("attributes") or {}).get("material", []))
                for o in scan.get("objects", [])
            }
    raise InputError(f"scan {scan_id} not found in {objects_json}")


def vertex_materials(vertex_object_ids: np.ndarray, materials: dict[int, list[str]],
                     vocabulary: list[str]) -> np.ndarray:
    """Per-vertex material index into `vocabulary` (-1 where the object has none in the vocabulary).

    An object with several materials takes the first one that is in the vocabulary.
    """
    lookup = {name: i for i, name in enumerate(vocabulary)}
    out = np.full(len(vertex_object_ids), -1, dtype=np.int64)
    for obj, names in materials.items():
        idx = next((lookup[n] for n in names if n in lookup), -1)
        if idx >= 0:
            out[vertex_object_ids == obj] = idx
    return out


_PLY_TYPES = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2", "ushort": "u2",
              "int16": "i2", "uint16": "u2", "int": "i4", "uint": "u4", "int32": "i4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def read_ply_vertex_property(path: str | Path, name: str) -> np.ndarray:
    """One per-vertex property (e.g. 3RScan's `objectId`) of a PLY file, ascii or binary.

    Mesh libraries drop custom vertex properties, so the header is parsed here; the vertex element must
    come first (true for the 3RScan and ScanNet label meshes).
    """
    raw = Path(path).read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError(f"{path} is not a PLY file")
    header = raw[:end].decode("ascii", "replace").splitlines()
    body = raw[raw.index(b"\n", end) + 1:]
    fmt = next((line.split()[1] for line in header if line.startswith("format")), "ascii")
    count, props, in_vertex = 0, [], False
    for line in header:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            count, in_vertex = int(parts[2]), True
        elif parts and parts[0] == "element":
            in_vertex = False
        elif in_vertex and parts[:1] == ["property"]:
            if parts[1] == "list":
                raise InputError(f"{path}: list properties on vertices are not supported")
            props.append((parts[2], _PLY_TYPES[parts[1]]))
    names = [p[0] for p in props]
    if name not in names:
        raise InputError(f"{path} has no vertex property {name!r} (has: {', '.join(names)})")
    if fmt == "ascii":
        rows = re.split(rb"\r?\n", body)[:count]
        table = np.array([row.split() for row in rows], dtype=np.float64)
        return table[:, names.index(name)]
    endian = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(n, endian + t) for n, t in props])
    return np.frombuffer(body, dtype=dtype, count=count)[name].copy()


def _check_count(ids: np.ndarray, num_vertices: int | None, path) -> None:
    if num_vertices is not None and len(ids) != num_vertices:
        raise InputError(f"{path} has {len(ids)} values but the mesh has {num_vertices} vertices; "
                         "use the mesh the annotations were made on")
