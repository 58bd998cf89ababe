"""What several commands share: the input/loader options, opening the input, printing query results."""

from __future__ import annotations

import argparse
import json
from typing import Any

from search3d_rec.errors import InputError
from search3d_rec.jsonable import to_jsonable

DEVICES = ("auto", "cpu", "cuda")
LEVELS = ("auto", "object", "segment")
MODES = ("avg", "max", "segment")


def parse_value(text: str) -> Any:
    """`--opt` value: int, float, bool ("true"/"false") or the text itself."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def loader_options(args: argparse.Namespace) -> dict:
    """Loader-specific options from the dedicated flags and repeated `--opt key=value`."""
    options: dict = {}
    for flag in ("rgb_topic", "depth_topic", "camera_info_topic", "world_frame", "pose_topic"):
        value = getattr(args, flag, None)
        if value is not None:
            options[flag] = value
    for item in getattr(args, "opt", None) or []:
        if "=" not in item:
            raise InputError(f"--opt expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        options[key.strip().replace("-", "_")] = parse_value(value.strip())
    return options


def add_input_arguments(p: argparse.ArgumentParser) -> None:
    """The positional input and the options that pick and configure its loader."""
    p.add_argument(
        "input",
        help="a scan folder, a capture (.sens, .r3d, ARKitScenes or ScanNet++ folder, transforms.json), a robot "
        "log (.mcap, .db3, .bag, rosbag2 folder), a Rerun .rrd, a COLMAP model, or 'synthetic[:kind?seed=..]'",
    )
    p.add_argument("--loader", help="force a loader by name instead of detecting it from the input")
    p.add_argument("--rgb-topic", dest="rgb_topic", help="robot logs: colour image topic")
    p.add_argument("--depth-topic", dest="depth_topic", help="robot logs: depth image topic")
    p.add_argument("--camera-info-topic", dest="camera_info_topic", help="robot logs: camera info topic")
    p.add_argument("--world-frame", dest="world_frame", help="robot logs: TF frame to express poses in")
    p.add_argument(
        "--pose-topic", dest="pose_topic", help="robot logs: PoseStamped/Odometry topic when there is no TF"
    )
    p.add_argument(
        "--poses",
        choices=["input", "kiss-icp"],
        default="input",
        help="where camera poses come from (kiss-icp: estimate them from depth)",
    )
    p.add_argument("--opt", action="append", metavar="KEY=VALUE", help="any other loader option (repeatable)")
    p.epilog = _inputs_epilog  # computed when help is shown (the parser class calls it)


def _inputs_epilog() -> str:
    from loaders import supported_inputs

    return "inputs: " + supported_inputs()


def open_input(args: argparse.Namespace):
    """The Scan of `args.input` (its poses estimated by KISS-ICP with `--poses kiss-icp`)."""
    from loaders import open_scan

    scan = open_scan(args.input, loader=args.loader, **loader_options(args))
    if args.poses == "kiss-icp":
        from loaders.kiss_icp import estimate_poses
        from loaders.robotlog.lidar import scan_lidar

        scan = estimate_poses(scan, lidar=scan_lidar(scan))
    return scan


def dumps(value: Any) -> str:
    """Indented JSON of `value` after `to_jsonable` (numpy, paths, NaN → null)."""
    return json.dumps(to_jsonable(value), indent=2)


def result_json(result) -> dict:
    """One query result as plain JSON data."""
    return {
        "query": result.query,
        "target": result.target,
        "hits": [
            {
                "rank": h.rank,
                "kind": h.kind,
                "id": int(h.id),
                "object_id": int(h.object_id),
                "score": round(float(h.score), 6),
                "label": h.label,
            }
            for h in result.hits
        ],
    }


def render_table(table, width: int) -> str:
    """A rich table rendered to text (no terminal needed)."""
    from rich.console import Console

    console = Console(width=width, record=True)
    with console.capture() as capture:
        console.print(table)
    return capture.get().rstrip()


def format_result(result) -> str:
    """One query result as a rich table."""
    from rich.table import Table

    table = Table(title=f"{result.query!r} ({result.target} level)", title_justify="left")
    for column in ("rank", "kind", "id", "object", "score"):
        table.add_column(column, justify="right" if column != "kind" else "left")
    for h in result.hits:
        table.add_row(str(h.rank + 1), h.kind, str(h.id), str(h.object_id), f"{h.score:.4f}")
    return render_table(table, 100)


def print_results(results: list, as_json: bool) -> None:
    """Query results as JSON or one table each."""
    if as_json:
        print(dumps([result_json(r) for r in results]))
    else:
        for r in results:
            print(format_result(r))


def config_option(p: argparse.ArgumentParser, flag: str, field: str, help: str, **kw) -> None:
    """An option that overrides `PipelineConfig.<field>` only when given (default None; the config's
    default, shown in the help, is the one default of the parameter)."""
    from search3d_rec.pipeline import PipelineConfig

    default = PipelineConfig.__dataclass_fields__[field].default
    p.add_argument(flag, dest=field, default=None, help=f"{help} (default: {default})", **kw)


def add_method_options(p: argparse.ArgumentParser) -> None:
    """The options that choose how a recording becomes a hierarchy (shared by `run` and `batch`)."""
    config_option(
        p, "--encoder", "encoder", "auto | siglip[:MODEL_OR_DIR] | openclip:MODEL[:PRETRAINED] | demo"
    )
    config_option(p, "--objects", "objects", "geometric | views | masks:PATH | gt")
    config_option(p, "--segments2d", "segments2d", "default | sam:CHECKPOINT")
    config_option(
        p, "--segments2d-depth", "segments2d_depth",
        "the depth the 2D segmenter sees: mesh (the scene mesh rendered at each pose; robust to sensor "
        "noise and holes) | sensor (the frame's depth, small holes filled)", choices=["mesh", "sensor"],
    )
    config_option(p, "--frame-step", "frame_step", "use every N-th frame for features", type=int)
    config_option(p, "--max-frames", "max_frames", "use at most N input frames", type=int)
    config_option(p, "--device", "device", "where the encoder runs", choices=DEVICES)
    p.add_argument(
        "--no-merge",
        dest="merge",
        action="store_const",
        const=False,
        default=None,
        help="skip semantic merging (ablation)",
    )


def pipeline_config(args: argparse.Namespace, **fixed):
    """`PipelineConfig` with every config option given on the command line (and `fixed`) applied."""
    import dataclasses

    from search3d_rec.pipeline import PipelineConfig

    given = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(PipelineConfig)
        if getattr(args, f.name, None) is not None
    }
    return PipelineConfig(**{**given, **fixed})
