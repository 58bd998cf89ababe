"""`search3d-rec bench --quick`: every section runs on the small room and prints numbers."""

import argparse
import json
import re

from stand_ins import HashEncoder

from search3d_rec.cli import bench


def _args(**kw):
    return argparse.Namespace(**{"quick": True, "encoder": "demo", "device": "cpu", "json": False, "quiet": True,
                                 **kw})


def _number_after(label: str, text: str) -> float:
    m = re.search(re.escape(label) + r"[^0-9\n]*([0-9][0-9,.e+-]*)", text)
    assert m, f"no number for {label!r}"
    return float(m.group(1).replace(",", ""))


def test_quick_bench_prints_every_section(capsys):
    assert bench.run(_args(json=True), encoder=HashEncoder()) == 0
    report = json.loads(capsys.readouterr().out)
    room = report["rooms"]["small"]
    assert room["frames"] == 10 and room["vertices"] > 0
    assert room["visibility dense/sparse memory"] > 1  # the dense tensor is the memory problem
    assert [r["segments"] for r in report["search"]] == [1_000, 10_000]
    fused = report["fused"]
    assert "sensor=kinect" in fused["uri"] and fused["stage 1 geometry s"] > 0  # the pipeline fused the frames
    assert fused["pipeline s (RerunRecorder)"] > 0
    assert room["session questions"] == 30 and room["session query p50 ms"] > 0  # an interactive session
    assert room["session first query ms"] > 0 and room["session record p50 ms"] > 0

    out = bench.format_report(report)  # what `bench --quick` prints without --json
    for label in ("synthetic render frames/s", "scan folder export frames/s", "scan folder read frames/s",
                  "MCAP write frames/s", "MCAP read frames/s", "stage 3 segments (Felzenszwalb) s",
                  "visibility dense/sparse time", "visibility dense/sparse memory", "stage 5b merging (semantic) s",
                  "recorder overhead %", ".rrd MB", ".s3d MB", "peak RSS MB", "crops/s", "ms per text query"):
        assert label in out, label
        if label != "recorder overhead %":  # may be negative on a busy machine
            assert _number_after(label, out) > 0, label
    assert "search latency" in out and "10,000" in out
    assert "fused path: mesh dropped" in out


def test_two_rooms_get_a_ratio_column():
    room = {"frames": 10, "vertices": 100, "resolution": "320×240"}
    text = bench.format_report({
        "rooms": {"default": room, "scaled": {**room, "frames": 20}}, "uris": {"default": "a", "scaled": "b"},
        "encoder": {"encoder": "x", "dim": 4, "crops/s": 1.0, "ms per text query": 1.0}, "search": [],
    })
    assert "scaled/default" in text
    assert re.search(r"frames\s*│\s*10\s*│\s*20\s*│\s*2\b", text)
