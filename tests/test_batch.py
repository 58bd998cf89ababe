"""`search3d-rec batch`: three small synthetic rooms and one corrupt log, in process and on a local Ray;
resumability, --force, identical scene files either way, and the cross-recording index built from them."""

import contextlib
import io
import json
import os
import time
import zipfile

import numpy as np
import pytest

from search3d_rec.cli import main
from search3d_rec.errors import InputError
from search3d_rec.scenefile import load_scene

ROOMS = [f"synthetic:small?seed={s}&frames=5&width=64&height=48" for s in (11, 12, 13)]
EXTRA = "synthetic:small?seed=14&frames=5&width=64&height=48"
COMMON = ["--encoder", "demo", "--frame-step", "2"]
RAY_DAEMONS = ("raylet", "gcs_server", "plasma_store")


def _call(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _summary(folder):
    with open(os.path.join(folder, "batch_summary.json")) as f:
        return {r["name"]: r for r in json.load(f)["recordings"]}


@pytest.fixture(scope="module")
def batch_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    bad = root / "broken.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)  # MCAP magic, then garbage
    out = root / "scenes"
    code, _, err = _call(["--quiet", "batch", *ROOMS, str(bad), "--out-dir", str(out), "--no-ray", *COMMON])
    return root, out, code, err


def test_batch_writes_scenes_and_reports_the_bad_input(batch_dir):
    root, out, code, err = batch_dir
    assert code == 2
    scenes = sorted(p.name for p in out.glob("*.s3d"))
    assert len(scenes) == 3
    assert (
        len([line for line in err.splitlines() if "broken.mcap" in line]) == 1
    )  # one line for the bad input
    assert "Traceback" not in err
    rows = _summary(out)
    assert rows["broken"]["status"] == "bad input"
    for name in scenes:
        row = rows[name[:-4]]
        assert row["status"] == "ok" and row["objects"] > 0 and row["segments"] > 0 and row["frames"] == 5
        scene = load_scene(out / name)
        assert scene.format_version == 2 and scene.views is not None
        assert (scene.views.object_frame >= 0).all() and (scene.views.segment_frame >= 0).all()
        assert scene.provenance["batch_fingerprint"]
    assert not list(out.glob(".*tmp"))  # no partial files


def test_rerun_skips_finished_recordings_and_force_redoes(batch_dir):
    root, out, _, _ = batch_dir
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.s3d")}
    code, _, _ = _call(["--quiet", "batch", *ROOMS, "--out-dir", str(out), "--no-ray", *COMMON])
    assert code == 0
    assert {r["status"] for r in _summary(out).values()} == {"skipped"}
    assert before == {p.name: p.stat().st_mtime_ns for p in out.glob("*.s3d")}
    # a changed setting changes the fingerprint: not skipped
    code, _, _ = _call(["--quiet", "batch", ROOMS[0], "--out-dir", str(out), "--no-ray", *COMMON, "--force"])
    assert code == 0
    rows = _summary(out)
    assert [r["status"] for r in rows.values()] == ["ok"]
    name = next(iter(rows))
    assert (out / f"{name}.s3d").stat().st_mtime_ns != before[f"{name}.s3d"]


def test_bad_arguments_are_one_line_usage_errors(tmp_path):
    code, _, err = _call(["batch", ROOMS[0], "--no-ray", "--workers", "2", "--out-dir", str(tmp_path)])
    assert code == 2 and "--no-ray" in err
    code, _, err = _call(
        ["--quiet", "batch", str(tmp_path / "nothing*.mcap"), "--no-ray", "--out-dir", str(tmp_path), *COMMON]
    )
    assert code == 2 and "no such file" in err


@pytest.mark.slow
def test_local_ray_gives_the_same_scenes_and_stops(batch_dir, tmp_path):
    import psutil

    _, out, _, _ = batch_dir
    ray_out = tmp_path / "ray"
    code, _, err = _call(["--quiet", "batch", *ROOMS, "--out-dir", str(ray_out), "--workers", "2", *COMMON])
    assert code == 0, err
    rows = _summary(ray_out)
    assert all(r["ray_address"].startswith("127.0.0.1:") for r in rows.values())
    by_worker = {}
    for r in rows.values():  # one encoder per worker process, reused for its recordings
        by_worker.setdefault(r["worker_pid"], set()).add(r["encoder_id"])
    assert len(by_worker) <= 2 and all(len(ids) == 1 for ids in by_worker.values())
    for p in out.glob("*.s3d"):
        a, b = load_scene(p), load_scene(ray_out / p.name)
        np.testing.assert_array_equal(a.hierarchy.object_ids, b.hierarchy.object_ids)
        np.testing.assert_array_equal(a.hierarchy.segment_ids, b.hierarchy.segment_ids)
        for fa, fb in (
            (a.hierarchy.object_features, b.hierarchy.object_features),
            (a.hierarchy.segment_features, b.hierarchy.segment_features),
        ):
            np.testing.assert_allclose(fa, fb, atol=2e-3)  # float16 rounding
    deadline = time.time() + 30  # the driver's own Ray processes (children of this process) must be gone
    while (left := [c for c in psutil.Process().children(recursive=True) if c.name() in RAY_DAEMONS]) and (
        time.time() < deadline
    ):
        time.sleep(0.5)
    assert not left


# --- the memory bound per worker ---------------------------------------------------------------------

# Five times the pixels of a room frame at 1280x960: well over a hundred MB more than a small room needs.
BIG_ROOM = "synthetic:small?seed=15&frames=2&width=2560&height=1920"


def _by_input(folder):
    return {r["input"]: r for r in _summary(folder).values()}


def _check_over_memory_run(out, code, err, inputs):
    """The big room is one line on stderr (input and reason), the others finish, exit 1, no partial file."""
    assert code == 1, err
    rows = _by_input(out)
    big = rows[BIG_ROOM]
    assert big["status"] == "over memory" and "--worker-memory" in big["message"], big
    lines = [line for line in err.splitlines() if BIG_ROOM in line]
    assert len(lines) == 1 and "over memory" in lines[0] and "Traceback" not in err
    assert not (out / f"{big['name']}.s3d").exists()
    for spec in inputs:
        if spec != BIG_ROOM:
            assert rows[spec]["status"] == "ok", rows[spec]
            load_scene(rows[spec]["scene"])
    assert not list(out.glob(".*tmp")) and not list(out.glob(".*over-memory*"))


def test_a_recording_above_worker_memory_is_stopped_and_the_rest_finish(batch_dir, tmp_path):
    from search3d_rec.cli.batch_worker import release_memory, rss_mb

    release_memory()  # the bound sits 400 MB above what this process holds now (small rooms need ~100)
    limit_gb = (rss_mb() + 400) / 1024
    inputs = [ROOMS[0], BIG_ROOM, ROOMS[1]]  # the one after the big room runs in the same process
    out = tmp_path / "scenes"
    code, _, err = _call(
        ["--quiet", "batch", *inputs, "--out-dir", str(out), "--no-ray", "--worker-memory", f"{limit_gb:.4f}"]
        + COMMON
    )
    _check_over_memory_run(out, code, err, inputs)


@pytest.mark.slow
def test_a_ray_worker_above_worker_memory_exits_and_a_fresh_one_takes_the_rest(tmp_path):
    calibrate = tmp_path / "calibrate"  # a Ray worker's peak on a small room (its first, with warm-up)
    code, _, err = _call(
        ["--quiet", "batch", ROOMS[2], "--out-dir", str(calibrate), "--workers", "1", *COMMON]
    )
    assert code == 0, err
    peak = next(iter(_summary(calibrate).values()))["peak_rss_mb"]
    inputs = [ROOMS[0], BIG_ROOM, ROOMS[1]]
    out = tmp_path / "scenes"
    code, _, err = _call(
        ["--quiet", "batch", *inputs, "--out-dir", str(out), "--workers", "1"]
        + ["--worker-memory", f"{(peak + 400) / 1024:.4f}", *COMMON]
    )
    _check_over_memory_run(out, code, err, inputs)
    rows = _by_input(out)
    assert rows[BIG_ROOM]["worker_died"]  # the process exited; a new worker did the room after it
    assert rows[ROOMS[1]]["worker_pid"] != rows[ROOMS[0]]["worker_pid"]


# --- the index over the batch's scenes ---------------------------------------------------------------


@pytest.fixture(scope="module")
def index_dir(batch_dir):
    _, out, _, _ = batch_dir
    index = out.parent / "fleet.index"
    code, stdout, err = _call(["index", "build", str(out / "*.s3d"), "--out", str(index)])
    assert code == 0, err
    assert "3 recordings" in stdout
    return index


def _search(index, query, *extra):
    code, stdout, err = _call(["search", str(index), "--query", query, "--json", *extra])
    assert code == 0, err
    return json.loads(stdout)[0]


def test_search_ranks_the_per_scene_best_object_first(batch_dir, index_dir):
    from search3d_rec.encoders import get_encoder
    from search3d_rec.retrieval import search_texts

    _, out, _, _ = batch_dir
    enc = get_encoder("demo")
    best = max(
        (
            (search_texts(load_scene(p).hierarchy, enc, ["chair"], target="object", top=1)[0].hits[0], p)
            for p in sorted(out.glob("*.s3d"))
        ),
        key=lambda hp: hp[0].score,
    )
    result = _search(index_dir, "chair", "--level", "object")
    top = result["hits"][0]
    assert result["exact"] and top["kind"] == "object"
    assert top["recording"] == best[1].stem and top["id"] == best[0].id
    assert top["score"] == pytest.approx(best[0].score, abs=1e-5)
    assert top["view_frame"] >= 0 and len(top["box"]) == 6
    assert "search3d-rec query" in top["view_command"]
    seg = _search(index_dir, "seat of the chair")
    assert seg["target"] == "segment" and seg["hits"][0]["kind"] == "segment"


def test_index_add_shows_the_new_scene_and_refuses_another_encoder(batch_dir, index_dir, tmp_path):
    _, out, _, _ = batch_dir
    code, _, err = _call(["--quiet", "batch", EXTRA, "--out-dir", str(tmp_path), "--no-ray", *COMMON])
    assert code == 0, err
    new = next(tmp_path.glob("*.s3d"))
    code, stdout, err = _call(["index", "add", str(index_dir), str(new)])
    assert code == 0 and "added 1" in stdout and "4 recordings" in stdout
    hits = _search(index_dir, "chair", "--level", "object", "--top", "100")["hits"]
    assert new.stem in {h["recording"] for h in hits}
    code, stdout, _ = _call(["index", "add", str(index_dir), str(new)])  # again: skipped
    assert "added 0" in stdout
    other = tmp_path / "other.s3d"
    _rewrite_encoder(new, other, "siglip:some-other-model")
    code, _, err = _call(["index", "add", str(index_dir), str(other)])
    assert code == 2 and "encoder" in err and "Traceback" not in err


def _rewrite_encoder(src, dst, name):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "header.json":
                header = json.loads(data)
                header["encoder"]["name"] = name
                data = json.dumps(header).encode()
            zout.writestr(item, data)


def test_search_of_a_missing_index_is_an_input_error(tmp_path):
    code, _, err = _call(["search", str(tmp_path / "none.index"), "--query", "chair"])
    assert code == 2 and "not a fleet index" in err
    with pytest.raises(InputError):
        from search3d_rec.fleet import build_index

        build_index([], tmp_path / "x.index")


@pytest.mark.slow
def test_ctrl_c_keeps_finished_scenes_and_leaves_no_partial_file(tmp_path):
    import signal
    import subprocess
    import sys

    out = tmp_path / "scenes"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "search3d_rec.cli",
            "--quiet",
            "batch",
            *ROOMS,
            "--out-dir",
            str(out),
            "--no-ray",
            *COMMON,
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 600
    while time.time() < deadline and not list(out.glob("*.s3d")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    finished = list(out.glob("*.s3d"))
    assert 1 <= len(finished) < len(ROOMS)
    for p in finished:
        load_scene(p)  # complete files only
    assert not list(out.glob(".*tmp"))
