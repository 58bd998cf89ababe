"""A batch's result: the table printed at the end, `batch_summary.json` beside the scenes, the exit code."""

from __future__ import annotations

import json

from search3d_rec.atomic import atomic_output
from search3d_rec.jsonable import to_jsonable

FAILED = ("bad input", "over memory", "error")


def exit_code(rows: list[dict]) -> int:
    """1 if any internal error or recording stopped above the memory bound (a resource failure: more memory
    may fix it, so it is not bad input), else 2 if any input was bad, else 0 (skipped counts as done)."""
    statuses = {r["status"] for r in rows}
    return 1 if statuses & {"error", "over memory"} else 2 if "bad input" in statuses else 0


def totals(rows: list[dict], wall: float) -> dict:
    """Wall time, the serial sum of per-recording seconds and CPU seconds per stage over the batch."""
    ran = [r for r in rows if r["status"] == "ok"]
    stage_cpu: dict[str, float] = {}
    for r in ran:
        for stage, sec in r.get("stage_cpu", {}).items():
            stage_cpu[stage] = stage_cpu.get(stage, 0.0) + sec
    return {
        "wall_seconds": wall,
        "serial_seconds": sum(r.get("seconds", 0.0) for r in rows if "seconds" in r),
        "cpu_seconds": sum(r.get("cpu_seconds", 0.0) for r in rows if "cpu_seconds" in r),
        "stage_cpu_seconds": stage_cpu,
        "peak_rss_mb": max((r.get("peak_rss_mb", 0.0) for r in rows), default=0.0),
        "counts": {s: sum(r["status"] == s for r in rows) for s in ("ok", "skipped", *FAILED)},
    }


def write_summary(path: str, rows: list[dict], wall: float) -> None:
    with atomic_output(path, "w") as f:
        json.dump(to_jsonable({"recordings": rows, "totals": totals(rows, wall)}), f, indent=1)


def print_summary(rows: list[dict], wall: float) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="batch", title_justify="left")
    for col in ("recording", "frames", "objects", "segments", "seconds", "peak MB", "status"):
        table.add_column(col, justify="left" if col in ("recording", "status") else "right")
    for r in rows:
        status = r["status"] if r["status"] == "ok" else f"{r['status']}: {r.get('message', '')}"
        table.add_row(
            r["name"],
            str(r.get("frames", "")),
            str(r.get("objects", "")),
            str(r.get("segments", "")),
            f"{r['seconds']:.1f}" if "seconds" in r else "",
            f"{r['peak_rss_mb']:.0f}" if "peak_rss_mb" in r else "",
            status,
        )
    t = totals(rows, wall)
    console = Console(width=140)
    console.print(table)
    counts = ", ".join(f"{v} {k}" for k, v in t["counts"].items() if v)
    console.print(
        f"{counts}; wall {t['wall_seconds']:.1f} s, serial sum {t['serial_seconds']:.1f} s, "
        f"CPU {t['cpu_seconds']:.1f} s, peak worker memory {t['peak_rss_mb']:.0f} MB"
    )
    if t["stage_cpu_seconds"]:
        console.print(
            "CPU s per stage: " + ", ".join(f"{k} {v:.1f}" for k, v in t["stage_cpu_seconds"].items())
        )
