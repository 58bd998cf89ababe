"""`search3d-rec` end to end on a small synthetic room: outputs, recording contents, query parity, errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from search3d_rec.cli import main

ROOM = "synthetic:small?seed=1"
QUERIES = ["wooden", "seat of the chair", "chair"]


@pytest.fixture(scope="module")
def run_outputs(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    rrd, scene = out / "run.rrd", out / "scene.s3d"
    argv = ["--quiet", "run", ROOM, "--encoder", "demo", "--out", str(rrd), "--scene-out", str(scene), "--json"]
    for q in QUERIES:
        argv += ["--query", q]
    code, stdout, _ = _call(argv)
    doc = json.loads(stdout)
    return code, rrd, scene, doc["queries"], doc["summary"]


def _call(argv):
    """Run the CLI in-process and capture its output."""
    import contextlib
    import io

    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(argv)
    return code, stdout.getvalue(), stderr.getvalue()


def test_run_writes_recording_and_scene(run_outputs):
    code, rrd, scene, results, summary = run_outputs
    assert code == 0
    assert rrd.exists() and rrd.stat().st_size > 0
    assert scene.exists() and scene.stat().st_size > 0
    assert [r["query"] for r in results] == QUERIES
    assert all(r["hits"] for r in results)
    assert not list(rrd.parent.glob(".*partial*"))  # no temporary files left behind
    assert summary["up"] == [0.0, 0.0, 1.0] and summary["up_source"] == "z-up input"
    assert summary["objects"] >= 1 and "1 gravity" in summary["timings"]


def test_recording_holds_every_step(run_outputs):
    from rerun.chunk import RrdReader

    _, rrd, _, _, _ = run_outputs
    schema = RrdReader(str(rrd)).store().schema()
    paths = set(schema.entity_paths())
    for expected in ("/world/scene", "/world/camera", "/world/camera/image/rgb", "/world/camera/image/depth",
                     "/world/camera/image/segments_2d", "/world/objects/boxes", "/world/merges/pair",
                     "/pipeline/crops", "/pipeline/merges", "/world/merges", "/pipeline/summary"):
        assert expected in paths, expected
    columns = set(schema.column_names_for(entity_path="/world/scene"))
    for layer in ("Objects", "Segments", "ObjectFeatures", "SegmentFeatures", "Heatmap"):
        assert any(c.endswith(f"{layer}:vertex_colors") for c in columns), (layer, columns)
    for part in ("heatmap", "results", "ranking", "scores", "text"):
        assert f"/world/queries/{part}" in paths
    timelines = {c.name for c in schema.index_columns()}
    assert {"frame", "sensor_time", "stage", "merge_step", "query"} <= timelines


def test_recording_verifies(run_outputs):
    _, rrd, _, _, _ = run_outputs
    rerun = Path(sys.executable).parent / "rerun"
    result = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_query_on_the_scene_file_matches_run(run_outputs):
    _, _, scene, results, _ = run_outputs
    argv = ["query", str(scene), "--json"]
    for q in QUERIES:
        argv += ["--query", q]
    code, stdout, _ = _call(argv)
    assert code == 0
    again = json.loads(stdout)
    for a, b in zip(results, again, strict=True):
        _same_ranking(a["hits"], b["hits"])


def _same_ranking(a: list[dict], b: list[dict], tol: float = 2e-3) -> None:
    """The same hits with the same scores, up to the float16 storage of the scene file: two hits whose
    scores differ by less than that rounding may trade places (or trade the last place)."""
    assert [h["score"] for h in a] == pytest.approx([h["score"] for h in b], abs=tol)
    score_a = {(h["kind"], h["id"]): h["score"] for h in a}
    for x, y in zip(a, b, strict=True):
        key = (y["kind"], y["id"])
        if key != (x["kind"], x["id"]):
            assert abs(score_a.get(key, a[-1]["score"]) - y["score"]) <= tol, (x, y)


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["run", "/no/such/input", "--encoder", "demo"], "no loader recognises"),
        (["run", ROOM, "--encoder", "nonsense"], "encoder"),
        (["run", ROOM, "--encoder", "demo", "--query", "flibbertigibbet chair"], "flibbertigibbet"),
        (["run", ROOM, "--encoder", "demo", "--segments2d", "sam:/no/such/checkpoint.pth"], "sam"),
        (["run", ROOM, "--encoder", "demo", "--objects", "masks:/no/such/masks.pt"], "masks.pt"),
        (["query", "/no/such/scene.s3d", "--query", "chair"], "not found"),
        (["run"], "input"),
        (["inspect", "synthetic:nowhere"], "nowhere"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, fragment, tmp_path):
    if argv[0] == "run":
        argv += ["--out", str(tmp_path / "x.rrd"), "--scene-out", str(tmp_path / "x.s3d")]
    code, stdout, stderr = _call(["--quiet", *argv])
    assert code == 2
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert fragment.lower() in lines[0].lower()
    assert "Traceback" not in stderr


def test_inspect_json_lists_every_frame():
    code, stdout, _ = _call(["inspect", ROOM, "--json"])
    assert code == 0
    doc = json.loads(stdout)
    frames = doc["per_frame"]
    assert len(frames) == 30
    assert {"index", "timestamp", "K", "cam_to_world"} <= set(frames[0])


def test_inspect_prints_the_cameras_up():
    code, stdout, _ = _call(["inspect", ROOM, "--json"])
    assert code == 0
    up = json.loads(stdout)["camera_up"]
    assert len(up) == 3 and abs(sum(v * v for v in up) - 1) < 1e-3 and up[2] > 0.95  # the room is Z-up
    code, stdout, _ = _call(["inspect", ROOM])
    assert "up          [" in stdout


def test_run_geometry_fused_ignores_the_given_mesh_and_keeps_json_on_stdout(tmp_path):
    from loaders import open_scan

    room = "synthetic:small?seed=1&frames=8"
    argv = ["run", room, "--encoder", "demo", "--geometry", "fused", "--out", "", "--query", "chair",
            "--scene-out", str(tmp_path / "fused.s3d"), "--json"]  # not --quiet: the bars must not reach stdout
    code, stdout, _ = _call(argv)
    assert code == 0
    summary = json.loads(stdout)["summary"]
    assert summary["vertices"] != open_scan(room).mesh.num_vertices and summary["objects"] >= 1
    code, _, stderr = _call(["--quiet", *argv[:-1], "--objects", "gt"])  # no ground truth on a fused mesh
    assert code == 2 and "error" in stderr
