"""The fused path's benchmark over room kinds and seeds, printed as a markdown table.

    python examples/bench_fused.py [--kinds living_room bedroom office laundry small]
        [--seeds 300 301 302] [--sensor kinect] [--poses input|kiss-icp] [--cache DIR] [--resume DIR]
        [--json OUT]

Each room is evaluated as `search3d-rec eval synthetic --geometry fused` does: once on its given mesh and
once with the mesh dropped, its frames (rendered through the sensor model) TSDF-fused at 2 cm and the
ground truth carried to the fused vertices; same demo encoder, same geometric object backend. One row per
room: part AP / AP50 / AP25 (joint "part of object" queries, segments + hierarchy (avg), score
confidence) on either geometry, the fused/given AP50 ratio and the class-agnostic object recall /
precision at IoU 0.5. Two summary rows: **pooled** — AP over all rooms' GT parts at once (what
`eval synthetic --seeds ...` reports for one kind) and object R/P over all GT objects; **mean over
rooms** — the mean of the per-room values (rooms where a geometry has no AP are left out of its mean).
With `--poses kiss-icp` the fused rows use poses estimated from depth and the table adds their error
(translation / rotation RMSE after a rigid alignment). `--resume DIR` keeps each finished room's
predictions so that an interrupted run continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from loaders import open_scan
from search3d_rec.cli.eval import fuse_for_eval, room_uri, synthetic_vocabulary
from search3d_rec.encoders import get_encoder
from search3d_rec.eval.metrics import Prediction, nanmean
from search3d_rec.eval.synthetic import RoomEval, room_predictions, summarize
from search3d_rec.jsonable import to_jsonable
from search3d_rec.pipeline import PipelineConfig

KINDS = ("living_room", "bedroom", "office", "laundry", "small")
HELD_OUT_SEEDS = (300, 301, 302)


def _compact(preds: list[Prediction]) -> list[Prediction]:
    """Predictions with vertex-index masks (a fraction of the boolean masks' memory)."""
    return [
        replace(p, mask=np.flatnonzero(p.mask).astype(np.int32)) if p.mask.dtype == bool else p for p in preds
    ]


def compact(room: RoomEval) -> RoomEval:
    """`room` with every prediction mask stored as vertex indices (metrics accept either)."""
    return replace(
        room,
        part_preds={k: _compact(v) for k, v in room.part_preds.items()},
        part_preds_ones=_compact(room.part_preds_ones),
        oracle_preds=_compact(room.oracle_preds),
        object_preds=_compact(room.object_preds),
        object_preds_ones=_compact(room.object_preds_ones),
    )


def evaluate_pair(kind: str, seed: int, args: argparse.Namespace, encoder, config: PipelineConfig) -> dict:
    """Given-mesh and fused RoomEval of one room, and the fusion record."""
    scan = open_scan(room_uri(kind, seed, args.frames, args.sensor))
    started = time.perf_counter()
    given = compact(room_predictions(scan, encoder, config, synthetic_vocabulary()))
    fused_scan, record = fuse_for_eval(scan, args.poses, args.voxel, args.cache)
    fused = compact(room_predictions(fused_scan.scan, encoder, config, synthetic_vocabulary()))
    record["seconds"] = time.perf_counter() - started
    return {"kind": kind, "seed": seed, "given": given, "fused": fused, "fusion": record, "gt": scan.gt}


def _part(summary: dict) -> tuple[float, float, float]:
    return summary["part"]["ap"], summary["part"]["ap50"], summary["part"]["ap25"]


def _rp(summary: dict) -> tuple[float, float]:
    return summary["proposals"]["recall50"], summary["proposals"]["precision50"]


def _pct(v: float) -> str:
    return "–" if v is None or math.isnan(v) else f"{100 * v:.1f}"


def _ratio(fused: float, given: float) -> str:
    return "–" if math.isnan(fused) or math.isnan(given) or given == 0 else f"{100 * fused / given:.0f} %"


def _row(name: str, g: dict, f: dict, extra: list[str]) -> str:
    cells = [
        name,
        " / ".join(_pct(v) for v in g["part"]),
        " / ".join(_pct(v) for v in f["part"]),
        _ratio(f["part"][1], g["part"][1]),
        " / ".join(f"{v:.2f}" for v in g["rp"]),
        " / ".join(f"{v:.2f}" for v in f["rp"]),
        *extra,
    ]
    return "| " + " | ".join(cells) + " |"


def table(rooms: list[dict], pooled: dict, poses: str) -> str:
    """The markdown table: one row per room, then the pooled and the mean-over-rooms rows."""
    header = [
        "room",
        "given part AP / AP50 / AP25",
        "fused part AP / AP50 / AP25",
        "AP50 fused / given",
        "given object R / P",
        "fused object R / P",
    ]
    if poses == "kiss-icp":
        header.append("pose error (cm / °)")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rooms:
        extra = []
        if poses == "kiss-icp":
            e = r["fusion"]["pose_error"]
            extra.append(f"{100 * e['ate_m']:.1f} / {e['rotation_deg']:.2f}")
        lines.append(_row(f"{r['kind']} {r['seed']}", r["given"], r["fused"], extra))
    blank = [""] if poses == "kiss-icp" else []
    lines.append(_row("**pooled**", pooled["given"], pooled["fused"], blank))
    mean = {
        g: {
            "part": tuple(nanmean(r[g]["part"][i] for r in rooms) for i in range(3)),
            "rp": tuple(nanmean(r[g]["rp"][i] for r in rooms) for i in range(2)),
        }
        for g in ("given", "fused")
    }
    lines.append(_row("**mean over rooms**", mean["given"], mean["fused"], blank))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kinds", nargs="+", default=list(KINDS))
    ap.add_argument("--seeds", type=int, nargs="+", default=list(HELD_OUT_SEEDS))
    ap.add_argument("--sensor", default="kinect", choices=["clean", "kinect"])
    ap.add_argument("--poses", default="input", choices=["input", "kiss-icp"])
    ap.add_argument("--frames", type=int, default=None, help="frames per room (default: the kind's)")
    ap.add_argument("--voxel", type=float, default=0.02)
    ap.add_argument("--cache", default=None, help="folder that keeps fused meshes between runs")
    ap.add_argument("--resume", default=None, help="folder that keeps finished rooms' predictions")
    ap.add_argument("--json", default=None, help="write per-room and pooled numbers to this file")
    args = ap.parse_args()

    encoder = get_encoder("demo")
    config = PipelineConfig()
    vocabulary = synthetic_vocabulary()
    rooms, results = [], []
    for kind in args.kinds:
        for seed in args.seeds:
            tag = f"{kind}-{seed}-{args.sensor}-{args.poses}-{args.frames}-{args.voxel}.pkl"
            path = Path(args.resume) / tag if args.resume else None
            if path is not None and path.exists():
                result = pickle.loads(path.read_bytes())
            else:
                result = evaluate_pair(kind, seed, args, encoder, config)
                if path is not None:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.with_suffix(".tmp").write_bytes(pickle.dumps(result))
                    path.with_suffix(".tmp").rename(path)
            results.append(result)
            row = {"kind": kind, "seed": seed, "fusion": result["fusion"]}
            for g in ("given", "fused"):
                s = summarize([result[g]], result["gt"], vocabulary)
                row[g] = {"part": _part(s), "rp": _rp(s), "proposals": s["proposals"]}
            rooms.append(row)
            print(
                f"{kind} {seed}: part AP50 given {_pct(row['given']['part'][1])} fused "
                f"{_pct(row['fused']['part'][1])}, {result['fusion']['seconds']:.0f} s",
                file=sys.stderr,
                flush=True,
            )
    gt = results[0]["gt"]
    pooled = {}
    for g in ("given", "fused"):
        s = summarize([r[g] for r in results], gt, vocabulary)
        pooled[g] = {"part": _part(s), "rp": _rp(s), "proposals": s["proposals"]}
    print(
        f"Part AP (percent, joint part-of-object queries, demo encoder, geometric objects), sensor "
        f"{args.sensor}, poses {args.poses}, seeds {args.seeds}; object R / P: class-agnostic at IoU 0.5\n"
    )
    print(table(rooms, pooled, args.poses))
    if args.json:
        doc = {"setup": vars(args), "rooms": rooms, "pooled": pooled}
        Path(args.json).write_text(json.dumps(to_jsonable(doc), indent=1))


if __name__ == "__main__":
    main()
