"""`search3d-rec eval synthetic`: the method's benchmark tables on procedural rooms with ground truth.

Opens the rooms (seeds below `TRAIN_SEED_START`, which the demo encoder never saw), hands them with the
world's vocabulary to `search3d_rec.eval.synthetic` and prints its numbers beside the paper's.

`--geometry fused [--sensor kinect] [--poses kiss-icp]` evaluates the headline path: each room on its given
mesh and again with the mesh dropped, its frames TSDF-fused (`search3d_rec.eval.fused`) and GT carried to
the fused vertices; both tables print side by side. `--cache DIR` keeps fused meshes between runs.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from search3d_rec.cli.common import DEVICES, dumps, render_table
from search3d_rec.errors import InputError
from search3d_rec.eval.fused import GEOMETRIES
from search3d_rec.eval.queries import Vocabulary
from search3d_rec.eval.synthetic import (
    EXTRA_VARIANTS,
    PAPER,
    PAPER_SOURCE,
    VARIANTS,
    room_predictions,
    summarize,
)
from search3d_rec.eval.transfer import TRANSFER_DISTANCE
from search3d_rec.pipeline import PipelineConfig


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("eval", help="benchmark the method on procedural rooms with ground truth")
    p.add_argument("dataset", choices=["synthetic"], help="which benchmark")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="room seeds (below 1000)")
    p.add_argument(
        "--kind", nargs="+", default=["living_room"],
        help="synthetic room kind(s), or 'all' for the five kinds; AP is pooled over every room",
    )
    p.add_argument("--frames", type=int, default=None, help="frames per room (default: the kind's)")
    p.add_argument("--encoder", default="demo", help="encoder spec (the demo encoder knows the rooms' words)")
    p.add_argument(
        "--objects", default="geometric", choices=["geometric", "views", "gt"], help="object proposals"
    )
    p.add_argument("--device", default="auto", choices=DEVICES)
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    add_fused_arguments(p)


def synthetic_vocabulary() -> Vocabulary:
    """The procedural world's words (its object/part catalogue and material adjectives)."""
    from loaders.synthetic import MATERIAL_ADJECTIVES, OBJECT_PARTS

    return Vocabulary({o: list(p) for o, p in OBJECT_PARTS.items()}, dict(MATERIAL_ADJECTIVES))


def room_kinds(args: argparse.Namespace) -> list[str]:
    """The room kinds to evaluate (`--kind` may name several, or 'all')."""
    from loaders.synthetic import ROOM_KINDS

    kinds = [args.kind] if isinstance(args.kind, str) else list(args.kind)
    if "all" in kinds:
        return list(ROOM_KINDS)
    bad = [k for k in kinds if k not in ROOM_KINDS]
    if bad:
        raise InputError(f"unknown room kind(s) {', '.join(bad)}; choose from {', '.join(ROOM_KINDS)} or all")
    return kinds


def rooms_of(args: argparse.Namespace) -> list[tuple[str, int]]:
    """(kind, seed) of every room to evaluate: each kind with each seed."""
    return [(kind, seed) for kind in room_kinds(args) for seed in args.seeds]


def room_uri(kind: str, seed: int, frames: int | None, sensor: str = "clean") -> str:
    """The loader URI of one synthetic room (rendered through the named sensor model unless "clean")."""
    return (
        f"synthetic:{kind}?seed={seed}"
        + (f"&frames={frames}" if frames else "")
        + (f"&sensor={sensor}" if sensor != "clean" else "")
    )


def run(args: argparse.Namespace, encoder=None) -> int:
    """Evaluate the rooms, print the table (or JSON); `encoder` overrides `--encoder` (tests). A fused
    geometry or a sensor model goes to `run_fused`."""
    from loaders import open_scan

    if getattr(args, "sensor", "clean") == "both":
        return run_sensors(args, encoder)
    if (
        getattr(args, "geometry", "given"),
        getattr(args, "sensor", "clean"),
        getattr(args, "poses", "input"),
    ) != ("given", "clean", "input"):
        return run_fused(args, encoder)
    _check_rooms(args)
    config, vocabulary, encoder, quiet = _setup(args, encoder)
    rooms, gt = [], None
    for kind, seed in rooms_of(args):
        scan = open_scan(room_uri(kind, seed, args.frames))
        rooms.append(room_predictions(scan, encoder, config, vocabulary))
        gt = scan.gt
        if not quiet:
            print(f"evaluated {scan.source} in {rooms[-1].seconds:.0f} s", file=sys.stderr)
    summary = summarize(rooms, gt, vocabulary)
    summary["setup"] = {
        "kind": " ".join(room_kinds(args)),
        "seeds": list(args.seeds),
        "frames": args.frames,
        "encoder": getattr(encoder, "name", args.encoder),
        "objects": args.objects,
    }
    if args.json:
        print(dumps({"ours": summary, "paper": PAPER, "paper_source": PAPER_SOURCE}))
    else:
        print(format_table(summary))
    return 0


def _pct(value: float) -> str:
    return "–" if value is None or math.isnan(value) else f"{100 * value:.1f}"


def _triple(d: dict, percent: bool = True) -> str:
    keys = [k for k in ("ap", "ap50", "ap25") if k in d]
    return " / ".join(_pct(d[k]) if percent else f"{d[k]:.1f}" for k in keys)


def table_rows(s: dict) -> list[tuple[str, str, str, str]]:
    """(section, metric, ours, paper) rows of the benchmark table; percentages."""
    paper = PAPER
    rows = [
        (
            "parts (joint queries)",
            "AP / AP50 / AP25, seg. + hierarchy (avg), score conf.",
            _triple(s["part"]),
            _triple(paper["part"], False),
        ),
        ("parts (joint queries)", "AP / AP50 / AP25, confidence 1.0", _triple(s["part_all_ones"]), ""),
        (
            "parts (joint queries)",
            "oracle: GT part segments, AP / AP50 / AP25",
            _triple(s["oracle"]),
            f"{paper['oracle']['ap']:.1f}",
        ),
    ]
    for name in VARIANTS + EXTRA_VARIANTS:
        rows.append(
            (
                "ablation (part AP / AP50 / AP25)",
                name,
                _triple(s["ablation"][name]),
                _triple(paper["ablation"][name], False) if name in paper["ablation"] else "",
            )
        )
    rows += [
        ("objects", "AP / AP50 / AP25, score conf.", _triple(s["object"]), _triple(paper["object"], False)),
        ("objects", "AP / AP50 / AP25, confidence 1.0", _triple(s["object_all_ones"]), ""),
        (
            "objects",
            "proposals recall / precision @ IoU 0.5 (class-agnostic)",
            f"{_pct(s['proposals']['recall50'])} / {_pct(s['proposals']['precision50'])}",
            "",
        ),
        (
            "materials",
            "mIoU / mAcc (object vertices)",
            f"{_pct(s['material']['miou'])} / {_pct(s['material']['macc'])}",
            f"{paper['material']['miou']:.1f} / {paper['material']['macc']:.1f}",
        ),
    ]
    ret = s["retrieval"]
    rows.append(("retrieval", "material precision@10, mean", _pct(ret["material_precision_at_10_mean"]), ""))
    for q, v in ret["material_precision_at_10"].items():
        rows.append(("retrieval", f"  precision@10 {q!r}", _pct(v), ""))
    rows.append(
        ("retrieval", "part query best-match IoU (top 10), mean", _pct(ret["part_best_match_iou_mean"]), "")
    )
    rows.append(
        (
            "retrieval",
            "part queries with best-match IoU ≥ 0.5",
            _pct(ret["part_queries_iou_at_least_0.5"]),
            "",
        )
    )
    for q, v in ret["part_best_match_iou"].items():
        rows.append(("retrieval", f"  best-match IoU {q!r}", _pct(v), ""))
    return rows


def format_table(s: dict) -> str:
    """The benchmark as one rich table (percent), the paper's numbers beside ours."""
    from rich.table import Table

    setup = s.get("setup", {})
    title = (
        f"Search3D on synthetic {setup.get('kind', '')} rooms, seeds {setup.get('seeds', '')}, "
        f"encoder {setup.get('encoder', '')}, objects {setup.get('objects', '')} (percent)"
    )
    table = Table(title=title, title_justify="left")
    table.add_column("metric")
    table.add_column("ours", justify="right")
    table.add_column(PAPER_SOURCE, justify="right")
    section = None
    for sec, metric, ours, paper in table_rows(s):
        if sec != section:
            if section is not None:
                table.add_section()
            table.add_row(f"[bold]{sec}[/bold]", "", "")
            section = sec
        table.add_row(metric, ours, paper)
    rooms = ", ".join(
        f"{r['name']}: {r['objects']} objects, {r['segments']}→{r['segments after merging']} "
        f"segments, {r['seconds']:.0f} s"
        for r in s.get("rooms", [])
    )
    return render_table(table, 130) + ("\n" + rooms if rooms else "")


# ------------------------------------------------------------------------- fused geometry


def add_fused_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--geometry",
        choices=GEOMETRIES,
        default="given",
        help="given: the rooms' meshes; fused: drop them, TSDF-fuse the frames (both are reported)",
    )
    p.add_argument(
        "--sensor",
        choices=["clean", "kinect", "both"],
        default="clean",
        help="render frames exactly (clean), through the Kinect-like noise model, or both side by side",
    )
    p.add_argument(
        "--poses",
        choices=["input", "kiss-icp"],
        default="input",
        help="poses for fusion: the rooms' own, or estimated from depth with KISS-ICP",
    )
    p.add_argument("--voxel", type=float, default=0.02, help="TSDF voxel size in metres (fused geometry)")
    p.add_argument("--cache", default=None, help="folder that keeps fused meshes between runs")


def _check_rooms(args: argparse.Namespace) -> None:
    """Seeds outside the demo encoder's training rooms, at least one frame."""
    from loaders.synthetic import TRAIN_SEED_START

    room_kinds(args)  # refuses unknown kinds
    bad = [s for s in args.seeds if not 0 <= s < TRAIN_SEED_START]
    if bad:
        raise InputError(
            f"seeds must lie in [0, {TRAIN_SEED_START}) (seeds from {TRAIN_SEED_START} on are the "
            f"demo encoder's training rooms); got {bad}"
        )
    if args.frames is not None and args.frames < 1:
        raise InputError("--frames must be at least 1")


def _check(args: argparse.Namespace) -> None:
    _check_rooms(args)
    if not 0.005 <= args.voxel <= 0.2:
        raise InputError(f"--voxel must be between 0.005 and 0.2 m, got {args.voxel}")


def fuse_for_eval(scan, poses: str, voxel: float, cache: str | None) -> tuple:
    """(FusedRoom, fusion record) of one room: its frames posed by `poses` ("input", or "kiss-icp":
    estimated from depth, anchored at the first frame's true pose) and TSDF-fused. The record holds the
    fused mesh's size and labelled fraction, and with KISS-ICP its pose error against the true poses."""
    from search3d_rec.eval.fused import fused_room

    record: dict = {"name": scan.source}
    if poses == "kiss-icp":
        from loaders.kiss_icp import estimate_poses, trajectory_errors

        truth = {info.index: info.cam_to_world for info in scan.infos}
        scan = estimate_poses(scan)
        errors = trajectory_errors([i.cam_to_world for i in scan.infos], [truth[i.index] for i in scan.infos])
        record["pose_error"] = {**errors, "skipped": len(truth) - len(scan.infos)}
    room = fused_room(scan, voxel=voxel, cache_dir=cache)
    record.update(vertices=room.scan.mesh.num_vertices, cached=room.cached, labelled=room.labelled_fraction)
    return room, record


def _setup(args: argparse.Namespace, encoder=None):
    """(config, vocabulary, encoder, quiet) shared by both evaluations; `encoder` overrides `--encoder`."""
    config = PipelineConfig(encoder=args.encoder, objects=args.objects, device=args.device)
    if encoder is None:
        from search3d_rec.encoders import get_encoder

        encoder = get_encoder(args.encoder, device=args.device)
    return config, synthetic_vocabulary(), encoder, getattr(args, "quiet", False) or args.json


def evaluate_sensor(args: argparse.Namespace, sensor: str, setup_of) -> dict:
    """{"ours": ..., ["given_mesh": ..., "fusion": ...]} of every room rendered through `sensor`: the given
    mesh's summary, and with --geometry fused the fused mesh's (then "ours") beside it."""
    from loaders import open_scan

    config, vocabulary, encoder, quiet = setup_of
    geometry, poses = getattr(args, "geometry", "given"), getattr(args, "poses", "input")
    given_rooms, fused_rooms, fusion, gt = [], [], [], None
    for kind, seed in rooms_of(args):
        scan = open_scan(room_uri(kind, seed, args.frames, sensor))
        gt = scan.gt
        given_rooms.append(room_predictions(scan, encoder, config, vocabulary))
        if geometry == "fused":
            started = time.perf_counter()
            room, record = fuse_for_eval(scan, poses, args.voxel, args.cache)
            fused_rooms.append(room_predictions(room.scan, encoder, config, vocabulary))
            record["seconds"] = time.perf_counter() - started - fused_rooms[-1].seconds
            fusion.append(record)
        if not quiet:
            print(f"evaluated {scan.source}", file=sys.stderr)
    setup = {
        "kind": " ".join(room_kinds(args)),
        "seeds": list(args.seeds),
        "frames": args.frames,
        "sensor": sensor,
        "poses": poses,
        "geometry": geometry,
        "encoder": getattr(encoder, "name", args.encoder),
        "objects": args.objects,
    }
    given = {**summarize(given_rooms, gt, vocabulary), "setup": {**setup, "geometry": "given"}}
    if geometry != "fused":
        return {"ours": given}
    fused = {**summarize(fused_rooms, gt, vocabulary), "setup": setup}
    info = {"rooms": fusion, "voxel": args.voxel, "transfer_distance": TRANSFER_DISTANCE}
    return {"ours": fused, "given_mesh": given, "fusion": info}


def _check_fused(args: argparse.Namespace) -> None:
    if getattr(args, "geometry", "given") == "given" and getattr(args, "poses", "input") != "input":
        raise InputError("--poses kiss-icp only changes the fused geometry; add --geometry fused")
    _check(args)


def run_fused(args: argparse.Namespace, encoder=None) -> int:
    """Evaluate on the given and (with --geometry fused) the fused meshes; print both tables or JSON."""
    _check_fused(args)
    doc = evaluate_sensor(args, getattr(args, "sensor", "clean"), _setup(args, encoder))
    if args.json:
        doc.update(paper=PAPER, paper_source=PAPER_SOURCE)
        print(dumps(doc))
    elif "fusion" in doc:
        print(format_comparison(doc["given_mesh"], doc["ours"], doc["fusion"]))
    else:
        print(format_table(doc["ours"]))
    return 0


SENSORS_BOTH = ("clean", "kinect")


def sensor_ratios(clean: dict, kinect: dict) -> dict:
    """Kinect / clean of the headline numbers (part AP50, part AP, oracle AP, object AP50)."""
    def ratio(a: float, b: float) -> float:
        return float("nan") if not b or math.isnan(a) or math.isnan(b) else a / b

    return {
        "part_ap50": ratio(kinect["part"]["ap50"], clean["part"]["ap50"]),
        "part_ap": ratio(kinect["part"]["ap"], clean["part"]["ap"]),
        "oracle_ap": ratio(kinect["oracle"]["ap"], clean["oracle"]["ap"]),
        "object_ap50": ratio(kinect["object"]["ap50"], clean["object"]["ap50"]),
    }


def run_sensors(args: argparse.Namespace, encoder=None) -> int:
    """`--sensor both`: every room with clean and with Kinect-model frames, the tables side by side and the
    Kinect / clean ratios of the headline numbers (with --geometry fused: both geometries per sensor)."""
    _check_fused(args)
    setup_of = _setup(args, encoder)
    docs = {sensor: evaluate_sensor(args, sensor, setup_of) for sensor in SENSORS_BOTH}
    clean, kinect = docs["clean"], docs["kinect"]
    ratios = {"given": sensor_ratios(clean.get("given_mesh", clean["ours"]), kinect.get("given_mesh", kinect["ours"]))}
    if "fusion" in kinect:
        ratios["fused"] = sensor_ratios(clean["ours"], kinect["ours"])
        # the headline target: the fused Kinect path against the given mesh's clean frames
        ratios["fused_kinect_vs_given_clean"] = sensor_ratios(clean["given_mesh"], kinect["ours"])
    if args.json:
        print(dumps({"sensors": docs, "kinect_vs_clean": ratios, "paper": PAPER, "paper_source": PAPER_SOURCE}))
        return 0
    columns = []
    for sensor in SENSORS_BOTH:
        doc = docs[sensor]
        if "fusion" in doc:
            columns += [(f"given, {sensor}", doc["given_mesh"]), (f"fused, {sensor}", doc["ours"])]
        else:
            columns.append((sensor, doc["ours"]))
    print(format_columns(columns, title_setup=kinect["ours"]["setup"]))
    lines = []
    for name, r in ratios.items():
        label = {"given": "given mesh", "fused": "fused mesh",
                 "fused_kinect_vs_given_clean": "fused Kinect vs given clean"}[name]
        lines.append(f"kinect / clean ({label}): part AP50 {_pct(r['part_ap50'])} %, part AP "
                     f"{_pct(r['part_ap'])} %, oracle AP {_pct(r['oracle_ap'])} %, object AP50 "
                     f"{_pct(r['object_ap50'])} %")
    print("\n".join(lines))
    return 0


def comparison_rows(*summaries: dict) -> list[tuple]:
    """(section, metric, value per summary..., paper) rows in the first table's order; a metric only some
    summaries have (a retrieval query whose class survives in one mesh only) shows "–" in the others."""
    rows: dict[tuple[str, str], list[str]] = {}
    for column, summary in enumerate(summaries):
        for section, metric, ours, paper in table_rows(summary):
            rows.setdefault((section, metric), ["–"] * len(summaries) + [paper])[column] = ours
    return [(section, metric, *values) for (section, metric), values in rows.items()]


def format_columns(columns: list[tuple[str, dict]], title_setup: dict | None = None) -> str:
    """One rich table: a column of numbers (percent) per (name, summary), the paper's beside them."""
    from rich.table import Table

    setup = title_setup or columns[0][1].get("setup", {})
    title = (
        f"Search3D on synthetic {setup.get('kind', '')} rooms, seeds {setup.get('seeds', '')}, sensor "
        f"{setup.get('sensor', 'clean')}, poses {setup.get('poses', 'input')}, encoder "
        f"{setup.get('encoder', '')}, objects {setup.get('objects', '')} (percent)"
    )
    table = Table(title=title, title_justify="left")
    for name in ("metric", *(n for n, _ in columns), PAPER_SOURCE):
        table.add_column(name, justify="left" if name == "metric" else "right")
    section = None
    for sec, metric, *values in comparison_rows(*(s for _, s in columns)):
        if sec != section:
            if section is not None:
                table.add_section()
            table.add_row(f"[bold]{sec}[/bold]", *[""] * (len(columns) + 1))
            section = sec
        table.add_row(metric, *values)
    return render_table(table, 110 + 20 * len(columns))


def format_comparison(given: dict, fused: dict, fusion: dict | None = None) -> str:
    """Given-mesh and fused-mesh numbers (percent) beside the paper's, then the rooms and the fusion."""
    lines = [format_columns([("given mesh", given), ("fused mesh", fused)], title_setup=fused.get("setup"))]
    for name, s in (("given", given), ("fused", fused)):
        rooms = ", ".join(
            f"{r['name']}: {r['objects']} objects, {r['segments']}→{r['segments after merging']} segments, "
            f"{r['seconds']:.0f} s"
            for r in s.get("rooms", [])
        )
        lines.append(f"{name}: {rooms}")
    if fusion:
        done = ", ".join(
            f"{r['name']}: {r['vertices']} vertices, {100 * r['labelled']:.1f} % labelled, {r['seconds']:.0f} s"
            + (" (cached)" if r["cached"] else "")
            + (
                f", KISS-ICP pose error {100 * r['pose_error']['ate_m']:.1f} cm / "
                f"{r['pose_error']['rotation_deg']:.2f}° RMSE"
                if "pose_error" in r
                else ""
            )
            for r in fusion["rooms"]
        )
        lines.append(
            f"fusion: {done}; GT carried by nearest GT vertex within {100 * fusion['transfer_distance']:.0f} cm"
        )
    return "\n".join(lines)
