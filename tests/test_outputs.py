"""The output-safety layer: outputs checked before any work, committed together, never half-written."""

from __future__ import annotations

import os

import pytest

from search3d_rec.errors import InputError
from search3d_rec.outputs import OutputPlan, partial_name, printable, remove_stale_partials


def _dead_pid() -> int:
    for pid in range(32000, 2, -1):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            continue
    raise RuntimeError("no free pid")


def test_refuses_inputs_same_files_and_directories(tmp_path):
    log = tmp_path / "log.mcap"
    log.write_bytes(b"x")
    (tmp_path / "d").mkdir()
    (tmp_path / "link").symlink_to(log)
    cases = [
        ({"--out": str(log)}, "overwrite the input"),
        ({"--out": str(tmp_path / "link")}, "overwrite the input"),
        ({"--out": str(tmp_path / "sub" / ".." / "log.mcap")}, "overwrite the input"),
        ({"--out": str(tmp_path / "a"), "--scene-out": str(tmp_path / "a")}, "same file"),
        ({"--out": str(tmp_path / "d")}, "existing directory"),
    ]
    for outputs, words in cases:
        with pytest.raises(InputError, match=words):
            OutputPlan(outputs, inputs=[str(log)])
    assert log.read_bytes() == b"x"


def test_impossible_targets_fail_before_work_and_leave_nothing(tmp_path):
    (tmp_path / "afile").write_text("x")
    for target in (tmp_path / "afile" / "out.rrd", "/proc/no-such-dir/out.rrd"):
        with pytest.raises(InputError, match="--out"):
            OutputPlan({"--out": str(target)}).prepare()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_commit_replaces_only_when_complete_and_discard_cleans(tmp_path):
    out = tmp_path / "new" / "deeper" / "scene.s3d"
    plan = OutputPlan({"--scene-out": str(out)}).prepare()
    assert plan.partial("--scene-out").exists() and not out.exists()
    plan.discard()
    assert not (tmp_path / "new").exists()  # folders the plan created go too

    old = tmp_path / "scene.s3d"
    old.write_bytes(b"old")
    with pytest.raises(RuntimeError), OutputPlan({"--scene-out": str(old)}) as plan:
        plan.partial("--scene-out").write_bytes(b"half")
        raise RuntimeError("late failure")
    assert old.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["scene.s3d"]

    with OutputPlan({"--scene-out": str(old)}) as plan:
        plan.partial("--scene-out").write_bytes(b"new")
    assert old.read_bytes() == b"new" and [p.name for p in tmp_path.iterdir()] == ["scene.s3d"]


def test_an_output_left_empty_is_not_committed(tmp_path):
    old = tmp_path / "run.rrd"
    old.write_bytes(b"old")
    with pytest.raises(InputError, match="nothing was written"), OutputPlan({"--out": str(old)}):
        pass
    assert old.read_bytes() == b"old"


def test_stale_partials_of_dead_processes_are_removed(tmp_path, caplog):
    dead = partial_name(tmp_path / "run.rrd", _dead_pid())
    alive = partial_name(tmp_path / "run.rrd", 1)
    mine = partial_name(tmp_path / "scene.s3d")
    for p in (dead, alive, mine):
        p.write_bytes(b"x")
    with caplog.at_level("WARNING", logger="search3d_rec"):
        removed = remove_stale_partials(tmp_path)
    assert removed == [dead] and alive.exists() and mine.exists()
    assert "stale partial" in caplog.text


def test_printable_escapes_and_shortens():
    assert printable("a\x1b[31mb\x07") == "a\\x1b[31mb\\x07"
    long = printable("x" * 10_000, 100)
    assert len(long) <= 100 and "chars" in long
