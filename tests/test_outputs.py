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


def test_outputs_must_be_regular_files_or_new_names(tmp_path):
    import socket

    os.mkfifo(tmp_path / "fifo")
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        with socket.socket(socket.AF_UNIX) as s:
            s.bind("sock")
            for name, words in (("fifo", "FIFO"), ("sock", "socket")):
                with pytest.raises(InputError, match=words):
                    OutputPlan({"--out": name})
    finally:
        os.chdir(here)
    with pytest.raises(InputError, match="character device"):
        OutputPlan({"--out": os.devnull})  # refused up front: /dev/null is never replaced
    (tmp_path / "to_null").symlink_to(os.devnull)
    with pytest.raises(InputError, match="character device"):
        OutputPlan({"--out": str(tmp_path / "to_null")})
    assert os.path.exists(os.devnull) and not os.path.isfile(os.devnull)


def test_hard_links_and_names_inside_an_input_folder_are_refused(tmp_path):
    scan = tmp_path / "scan"
    (scan / "pose").mkdir(parents=True)
    (scan / "pose" / "0.txt").write_text("1 0 0 0\n")
    log = tmp_path / "log.mcap"
    log.write_bytes(b"log")
    os.link(log, tmp_path / "alias.rrd")
    os.link(scan / "pose" / "0.txt", tmp_path / "pose_alias.rrd")
    cases = [
        ({"--out": str(tmp_path / "alias.rrd")}, [log], "same file as the input"),
        ({"--out": str(tmp_path / "pose_alias.rrd")}, [scan], "same file as the input"),
        ({"--scene-out": str(scan / "new.s3d")}, [scan], "inside the input folder"),
        ({"--out": str(scan / "pose" / "sub" / "run.rrd")}, [scan], "inside the input folder"),
    ]
    for outputs, inputs, words in cases:
        with pytest.raises(InputError, match=words):
            OutputPlan(outputs, inputs=inputs)
    os.link(tmp_path / "log.mcap", tmp_path / "other.rrd")
    with pytest.raises(InputError, match="same file"):  # two outputs that are one file
        OutputPlan({"--out": str(tmp_path / "alias.rrd"), "--scene-out": str(tmp_path / "other.rrd")})
    OutputPlan({"--out": str(tmp_path / "new.rrd")}, inputs=[log, scan])  # a new name beside them is fine


def test_clean_up_removes_only_this_tools_own_partials(tmp_path):
    dead = _dead_pid()
    ours = partial_name(tmp_path / "run.rrd", dead)
    users = [
        tmp_path / f".notes.txt.{dead}.tmp",  # an editor's backup
        tmp_path / f".run.rrd.{dead}.partial",  # the old naming, or another program's
        tmp_path / f".run.rrd.{dead}.s3drec-0123456789.partial",  # the mark with a wrong tag
        tmp_path / ours.name.replace("run.rrd", "other.rrd", 1),  # our name renamed: its tag no longer fits
    ]
    for p in [ours, *users]:
        p.write_bytes(b"x")
    link = partial_name(tmp_path / "scene.s3d", dead)
    link.symlink_to(tmp_path / f".notes.txt.{dead}.tmp")
    assert remove_stale_partials(tmp_path) == [ours]
    assert all(p.exists() for p in users) and link.is_symlink()


def test_partial_names_carry_the_mark_pid_and_tag(tmp_path):
    from search3d_rec.atomic import parse_temp_name, temp_name

    name = partial_name(tmp_path / "scene.s3d", 4242).name
    assert name.startswith(".scene.s3d.4242.s3drec-") and name.endswith(".partial")
    assert parse_temp_name(name) == ("scene.s3d", 4242)
    assert parse_temp_name(temp_name("x.json", "tmp", 7).name) == ("x.json", 7)
    assert parse_temp_name(name.replace("4242", "4243")) is None


def test_commit_is_not_split_by_a_signal(tmp_path):
    """A signal during the renames: a final commit notes it (every output in place, the command goes on);
    a batch recording's commit raises it after both renames."""
    import signal

    from search3d_rec import interrupts

    previous = interrupts.install()
    try:
        for final in (True, False):
            outs = {f: tmp_path / f"{f.strip('-')}.{final}" for f in ("--out", "--scene-out")}
            for path in outs.values():
                path.write_bytes(b"old")
            plan = OutputPlan(outs).prepare()
            for flag in outs:
                plan.partial(flag).write_bytes(b"new")
            real_replace = os.replace

            def replace_and_signal(src, dst, _real=real_replace):
                _real(src, dst)
                os.kill(os.getpid(), signal.SIGTERM)  # arrives between the renames

            os.replace = replace_and_signal
            try:
                if final:
                    plan.commit(final=True)
                    assert interrupts.late_signal() == signal.SIGTERM
                else:
                    with pytest.raises(interrupts.Terminated):
                        plan.commit(final=False)
            finally:
                os.replace = real_replace
            assert all(p.read_bytes() == b"new" for p in outs.values())
            interrupts.install()  # a fresh command: raising handlers, nothing noted
    finally:
        interrupts.restore(previous)
