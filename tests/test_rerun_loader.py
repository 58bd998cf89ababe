"""The Rerun data-loader plugin `rerun-loader-search3d`: exit 66 for files that are not scene files, a valid
recording on stdout (scene mesh, layers, the run's blueprint) for one that is."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOM = "synthetic:small?seed=1&frames=6&width=64&height=48&objects=2"


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from search3d_rec.cli import main

    out = tmp_path_factory.mktemp("plugin") / "scene.s3d"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["--quiet", "run", ROOM, "--encoder", "demo", "--out", "", "--scene-out", str(out)]) == 0
    return out


def plugin(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "search3d_rec.cli.rerun_loader", *argv],
        cwd=cwd, capture_output=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "RERUN_LOG_TIME": "0"},
    )


def test_the_executable_is_declared():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["rerun-loader-search3d"] == "search3d_rec.cli.rerun_loader:main"


def test_not_a_scene_file_exits_66(tmp_path):
    from search3d_rec.cli.rerun_loader import main

    other = tmp_path / "notes.txt"
    other.write_text("hello")
    zipped = tmp_path / "other.zip"
    import zipfile

    with zipfile.ZipFile(zipped, "w") as zf:
        zf.writestr("header.json", '{"format": "something else"}')
    assert main([str(other), "--application-id", "x", "--recording-id", "y"]) == 66
    assert main([str(zipped)]) == 66
    assert main([str(tmp_path / "missing.ply")]) == 66


def test_a_damaged_scene_file_is_one_line(tmp_path, capsys):
    from search3d_rec.cli.rerun_loader import main

    bad = tmp_path / "bad.s3d"
    bad.write_bytes(b"PK\x03\x04 not really")
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rerun-loader-search3d:")


def test_scene_file_becomes_a_recording_on_stdout(scene, tmp_path):
    from rerun.chunk import RrdReader

    from search3d_rec.scenefile import load_scene

    done = plugin(str(scene), "--application-id", "scene.s3d", "--recording-id", "shared-id",
                  "--entity-path-prefix", "/x", "--time_sequence", "frame=3", "--some-future-flag", cwd=tmp_path)
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    rrd = tmp_path / "out.rrd"
    rrd.write_bytes(done.stdout)
    reader = RrdReader(str(rrd))
    (recording,) = reader.recordings()
    assert recording.recording_id == "shared-id" and recording.application_id == "scene-s3d"
    assert reader.blueprints(), "the run's blueprint travels with the recording"
    mesh = load_scene(scene).mesh
    columns = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            columns.setdefault((chunk.entity_path, name), batch.column(name))
    positions = columns[("/world/scene", "Mesh3D:vertex_positions")].to_pylist()[0]
    assert len(positions) == mesh.num_vertices
    for layer in ("Objects", "Segments", "ObjectFeatures", "SegmentFeatures"):
        assert ("/world/scene", f"{layer}:vertex_colors") in columns
    assert ("/world/objects/boxes", "Boxes3D:centers") in columns
    verify = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(rrd)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
