"""`inspect` on a robot log that `run` cannot use (no camera, no depth, ...): still show what is there.

A ROS log with only /odom, /tf and /amcl_pose is a valid log, just not one the method can run on, so
`inspect` prints its topic table (types, counts, rates), its TF frames and one line saying why `run` would
refuse it, and exits 0; `--json` carries the same with `"runnable": false` and the reason. This holds for
every robot-log container (MCAP, rosbag2 sqlite3, ROS 1 bags).
"""

from __future__ import annotations

from search3d_rec.cli.console import one_line
from search3d_rec.errors import InputError

# robot-log loader → the function that indexes such a log (module, name)
LOG_INDEXERS = {
    "mcap": ("loaders.mcap.index", "index_for"),
    "rosbag2": ("loaders.rosbag.reader", "index_for_rosbag2"),
    "rosbag1": ("loaders.rosbag.reader", "index_for_rosbag1"),
}


def describe_robot_log(uri: str, loader: str, options: dict) -> dict:
    """`loaders.robotlog.describe.describe_log` of a robot log opened by the named loader."""
    from importlib import import_module

    from loaders.robotlog.describe import describe_log

    module, name = LOG_INDEXERS[loader]
    return describe_log(getattr(import_module(module), name)(uri), uri, **options)


def unrunnable_log(uri: str, loader: str | None, options: dict, err: InputError) -> dict | None:
    """The log's description with `runnable: false` and the reason, or None when it is not a readable log."""
    from loaders import find_loader

    try:
        spec = find_loader(str(uri), loader)
    except InputError:
        return None
    if spec.name == "rrd":
        return _unrunnable_rrd(uri, err)
    if spec.name not in LOG_INDEXERS:
        return None
    try:
        description = describe_robot_log(uri, spec.name, options)
    except InputError:
        return None
    if not description.get("topics"):
        return None  # nothing readable at all: the loader's error says why
    return {
        "input": str(uri),
        "loader": spec.name,
        "runnable": False,
        "reason": one_line(str(err)),
        "mcap": description,
    }


def _unrunnable_rrd(uri: str, err: InputError) -> dict | None:
    from loaders.rrd.reader import describe_rrd

    try:
        description = describe_rrd(uri)
    except InputError:
        return None
    return {"input": str(uri), "loader": "rrd", "runnable": False, "reason": one_line(str(err)), "rrd": description}


def format_rrd(r: dict) -> str:
    """A recording's camera candidates and timelines."""
    lines = [f"timelines: {', '.join(f'{k} ({v})' for k, v in r.get('timelines', {}).items()) or 'none'}"]
    cams = r.get("cameras") or []
    lines.append("cameras (--opt camera=…):" if cams else "cameras: none (a Pinhole with a colour and a depth image below it)")
    for c in cams:
        lines.append(
            f"  {one_line(c['camera'], 80)}  colour {one_line(c['color'], 60)}  depth {one_line(c['depth'], 60)}"
            f"  timelines {', '.join(c['timelines']) or 'none'}"
        )
    if r.get("damage"):
        lines.append(f"damage: {one_line(r['damage'])}")
    return "\n".join(lines)


def format_overview(d: dict) -> str:
    """Topic table, TF frames and the reason `run` would refuse the log."""
    if "rrd" in d:
        return "\n".join([f"{one_line(d['input'], 120)}  (rrd: {d['rrd'].get('chunks', 0)} chunks)",
                          format_rrd(d["rrd"]), f"runnable: no — {d['reason']}"])
    log = d["mcap"]
    lines = [
        f"{one_line(d['input'], 120)}  ({d['loader']}: {log.get('messages', 0)} messages, "
        f"{log.get('duration_s', 0.0):.1f} s)",
        "topics:",
    ]
    for topic in log.get("topics", []):
        lines.append(
            f"  {one_line(topic.get('topic'), 80)}  {one_line(topic.get('type'), 60)}  {topic.get('count')} msgs"
            f"  {topic.get('rate_hz') or 0:.1f} Hz"
        )
    frames = log.get("tf_frames") or []
    lines.append("TF frames: " + (", ".join(one_line(f, 60) for f in frames) or "none"))
    if log.get("damage"):
        lines.append(f"damage: {one_line(log['damage'])}")
    lines.append(f"runnable: no — {d['reason']}")
    return "\n".join(lines)
