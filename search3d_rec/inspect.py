"""What a `Scan` holds, without reading any pixels: a JSON-ready dict and a short text for people.

`search3d-rec inspect INPUT [--json]` prints `format_description(describe_scan(scan))` (or the dict).
"""

from __future__ import annotations

import numpy as np

from search3d_rec.jsonable import to_jsonable
from search3d_rec.scan import Scan


def _matrix(M: np.ndarray | None) -> list | None:
    return None if M is None else np.asarray(M, dtype=np.float64).tolist()


def _time_span(scan: Scan) -> dict | None:
    if not scan.infos:
        return None
    stamps = [int(i.timestamp) for i in scan.infos]
    first, last = min(stamps), max(stamps)
    duration = (last - first) / 1e9
    rate = (len(stamps) - 1) / duration if duration > 0 else None
    return {"first_ns": first, "last_ns": last, "duration_s": duration, "rate_hz": rate}


def _intrinsics(scan: Scan) -> dict | None:
    if not scan.infos:
        return None
    K0 = scan.infos[0].K
    varies = any(not np.allclose(i.K, K0) for i in scan.infos) or len({(i.width, i.height) for i in scan.infos}) > 1
    return {"K": _matrix(K0), "varies": bool(varies)}


def _mesh(scan: Scan) -> dict | None:
    m = scan.mesh
    if m is None:
        return None
    return {"vertices": m.num_vertices, "faces": int(m.faces.shape[0]), "colors": m.colors is not None}


def _label_counts(index: np.ndarray, labels: list[str]) -> dict[str, int]:
    """Vertices per label name (only labels that occur; -1 = none is left out)."""
    values, counts = np.unique(np.asarray(index).ravel(), return_counts=True)
    return {labels[k] if k < len(labels) else str(k): int(n) for k, n in zip(values.tolist(), counts, strict=True) if k >= 0}


def _ground_truth(scan: Scan) -> dict | None:
    gt = scan.gt
    if gt is None:
        return None
    objects = np.unique(gt.object_instance[gt.object_instance >= 0])
    parts = np.unique(gt.part_instance[gt.part_instance >= 0])
    return {
        "objects": int(objects.size),
        "parts": int(parts.size),
        "object_classes": _label_counts(gt.object_class, gt.object_labels),
        "part_classes": _label_counts(gt.part_class, gt.part_labels),
        "materials": _label_counts(gt.material, gt.material_labels),
        "colors": _label_counts(gt.color_name, gt.color_labels),
    }


def describe_scan(scan: Scan, per_frame: bool = False) -> dict:
    """Counts and metadata of a scan (JSON-serialisable); `per_frame` adds index/timestamp/K/pose lists."""
    posed = sum(i.cam_to_world is not None for i in scan.infos)
    out = {
        "loader": scan.loader,
        "name": scan.name,
        "source": scan.source,
        "frames": len(scan),
        "resolution": list(scan.resolution) if scan.resolution else None,
        "intrinsics": _intrinsics(scan),
        "time": _time_span(scan),
        "pose_source": scan.pose_source or None,
        "posed_frames": posed,
        "mesh": _mesh(scan),
        "ground_truth": _ground_truth(scan),
        "skipped_frames": len(scan.skipped_frames),
        "metadata": to_jsonable(scan.metadata, strict=False),
        "camera_up": _camera_up(scan),
    }
    if per_frame:
        out["per_frame"] = [
            {"index": int(i.index), "timestamp": int(i.timestamp), "K": _matrix(i.K), "cam_to_world": _matrix(i.cam_to_world)}
            for i in scan.infos
        ]
    return out


def _camera_up(scan: Scan) -> list[float] | None:
    """The cameras' mean up (−image y) in the input's world frame: the gravity estimate without a mesh."""
    from search3d_rec.gravity import camera_up

    up = camera_up([i.cam_to_world for i in scan.infos])
    return None if up is None else [round(float(v), 4) for v in up]


def format_description(d: dict) -> str:
    """A few lines for a terminal."""
    lines = [f"{d['name']}  ({d['loader'] or 'unknown loader'}: {d['source']})"]
    lines.extend(_input_lines((d.get("metadata") or {}).get("input")))
    res = "x".join(str(v) for v in d["resolution"]) if d["resolution"] else "-"
    lines.append(f"frames      {d['frames']} at {res}, {d['posed_frames']} posed"
                 + (f" ({d['pose_source']})" if d["pose_source"] else "")
                 + (f", {d['skipped_frames']} skipped" if d["skipped_frames"] else ""))
    if d["intrinsics"]:
        K = d["intrinsics"]["K"]
        lines.append(f"intrinsics  fx={K[0][0]:.2f} fy={K[1][1]:.2f} cx={K[0][2]:.2f} cy={K[1][2]:.2f}"
                     + (" (varies per frame)" if d["intrinsics"]["varies"] else ""))
    t = d["time"]
    if t:
        rate = f", {t['rate_hz']:.2f} Hz" if t["rate_hz"] else ""
        lines.append(f"time        {t['duration_s']:.3f} s{rate} (first stamp {t['first_ns']} ns)")
    m = d["mesh"]
    lines.append(f"mesh        {m['vertices']} vertices, {m['faces']} faces" + (", coloured" if m["colors"] else "")
                 if m else "mesh        none")
    if d.get("camera_up") is not None:
        lines.append(f"up          {d['camera_up']} (cameras' mean up, input frame; `run` refines it with the floor)")
    g = d["ground_truth"]
    if g:
        top = ", ".join(f"{k} {v}" for k, v in sorted(g["object_classes"].items(), key=lambda kv: -kv[1])[:6])
        lines.append(f"ground truth {g['objects']} objects, {g['parts']} parts; vertices per class: {top}")
    else:
        lines.append("ground truth none")
    return "\n".join(lines)


def _input_lines(note: dict | None) -> list[str]:
    """What a capture loader found and converted (`metadata["input"]`), when it says."""
    if not isinstance(note, dict):
        return []

    def wh(v) -> str:
        return "x".join(str(x) for x in v) if isinstance(v, (list, tuple)) and len(v) == 2 else "-"

    lines = [
        f"format      {note.get('format', '-')}: {note.get('frames_in_file', '-')} frames in the file, "
        f"{note.get('valid_poses', '-')} with a valid pose",
        f"images      colour {wh(note.get('color_resolution'))}, depth {wh(note.get('depth_resolution'))}, "
        f"delivered {wh(note.get('delivered_resolution'))}; depth units: {note.get('depth_units', '-')}",
        f"camera      {note.get('camera_convention', '-')}; world {note.get('world', '-')}",
    ]
    converted = note.get("converted") or []
    lines.append("converted   " + ("; ".join(converted) if converted else "nothing"))
    lacks = note.get("lacks") or []
    if lacks:
        lines.append("lacks       " + "; ".join(lacks))
    return lines
