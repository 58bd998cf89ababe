"""`inspect` on a robot log that `run` cannot use (no camera, no depth, ...): still show what is there.

A ROS 2 log with only /odom, /tf and /amcl_pose is a valid log, just not one the method can run on, so
`inspect` prints its topic table (types, counts, rates), its TF frames and one line saying why `run` would
refuse it, and exits 0; `--json` carries the same with `"runnable": false` and the reason.
"""

from __future__ import annotations

from search3d_rec.cli.console import one_line
from search3d_rec.errors import InputError


def unrunnable_log(uri: str, loader: str | None, options: dict, err: InputError) -> dict | None:
    """The log's description with `runnable: false` and the reason, or None when it is not a readable log."""
    from loaders import find_loader

    try:
        spec = find_loader(str(uri), loader)
    except InputError:
        return None
    if spec.name != "mcap":
        return None
    from loaders.mcap.describe import describe_mcap

    try:
        description = describe_mcap(uri, **options)
    except InputError:
        return None
    if not description.get("topics"):
        return None  # nothing readable at all: the loader's error says why
    return {
        "input": str(uri),
        "loader": "mcap",
        "runnable": False,
        "reason": one_line(str(err)),
        "mcap": description,
    }


def format_overview(d: dict) -> str:
    """Topic table, TF frames and the reason `run` would refuse the log."""
    mcap = d["mcap"]
    lines = [
        f"{one_line(d['input'], 120)}  (mcap: {mcap.get('messages', 0)} messages, "
        f"{mcap.get('duration_s', 0.0):.1f} s)",
        "MCAP topics:",
    ]
    for topic in mcap.get("topics", []):
        lines.append(
            f"  {one_line(topic.get('topic'), 80)}  {one_line(topic.get('type'), 60)}  {topic.get('count')} msgs"
            f"  {topic.get('rate_hz') or 0:.1f} Hz"
        )
    frames = mcap.get("tf_frames") or []
    lines.append("TF frames: " + (", ".join(one_line(f, 60) for f in frames) or "none"))
    if mcap.get("damage"):
        lines.append(f"damage: {one_line(mcap['damage'])}")
    lines.append(f"runnable: no — {d['reason']}")
    return "\n".join(lines)
