"""What a robot log holds and what the loader would choose from it (`search3d-rec inspect`)."""

from __future__ import annotations

import os

from loaders.kiss_icp import ODOMETRY_FRAME
from loaders.robotlog.index import LogIndex
from loaders.robotlog.reader import conventions
from loaders.robotlog.topics import make_plan
from search3d_rec.errors import InputError


def describe_log(index: LogIndex, path: str | os.PathLike, **options) -> dict:
    """Topics (type, count, rate, encoding, frame), TF frames, damage, and what auto-detection chose."""
    topics = []
    for t in sorted(index.topics.values(), key=lambda t: t.topic):
        span = (t.last_log - t.first_log) / 1e9
        topics.append(
            {
                "topic": t.topic,
                "type": t.schema,
                "count": t.count,
                "rate_hz": round((t.count - 1) / span, 2) if span > 0 else None,
                "encoding": t.encoding or None,
                "frame_id": t.frame_id or None,
                "size": list(t.size) if t.size else None,
                "role": t.role or None,
            }
        )
    first = min((t.first_log for t in index.topics.values()), default=0)
    last = max((t.last_log for t in index.topics.values()), default=0)
    out = {
        "path": str(path),
        "container": index.container,
        "files": [str(f) for f in index.files],
        "messages": sum(t.count for t in index.topics.values()),
        "duration_s": (last - first) / 1e9,
        "topics": topics,
        "tf_frames": index.tf.frames(),
        "tf_edges": [{"parent": p, "child": c, "static": s, "samples": n} for p, c, s, n in index.tf.edges()],
        "damage": index.damage.summary() or None,
        "chosen": None,
        "problem": None,
    }
    try:
        plan = make_plan(index, options)
    except InputError as err:
        out["problem"] = str(err)
        return out
    out["chosen"] = {
        "rgb_topic": plan.color.topic,
        "depth_topic": plan.depth.topic,
        "camera_info_topic": plan.color_info,
        "depth_info_topic": plan.depth_info,
        "depth_aligned": plan.aligned,
        "camera_frame": plan.color.frame_id,
        "world_frame": ODOMETRY_FRAME if plan.lidar else plan.world,
        "pose_source": plan.pose_source,
        "lidar_topic": plan.lidar.topic if plan.lidar else None,
        "frames": len(plan.infos),
        "resolution": list(plan.target_size),
        "skipped": dict(plan.skipped),
        **conventions(index, plan),
    }
    return out
