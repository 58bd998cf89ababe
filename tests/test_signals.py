"""Ctrl-C and SIGTERM at known points of a command: before the commit exit 130 / 143 with one line, no
partial file and the old outputs intact; during or after the commit exit 0, every output replaced, one
line saying it finished. The child pauses at a named point (`search3d_rec.interrupts.pause_point`) and
handles the signal before it goes on, so no outcome depends on how busy the machine is."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from corpus.reliability import Paused

ROOM = "synthetic:small?seed=1&frames=6&width=64&height=48&objects=2"
RUN = ["--quiet", "run", ROOM, "--encoder", "demo", "--out", "run.rrd", "--scene-out", "scene.s3d"]
OLD = {"run.rrd": b"old recording", "scene.s3d": b"old scene"}


def _signal_at(tmp_path: Path, point: str, sig: int, argv=RUN, old=OLD) -> tuple[int, list[str], str]:
    for name, data in old.items():
        (tmp_path / name).write_bytes(data)
    child = Paused(argv, tmp_path, point)
    assert child.wait_reached(), f"never paused at {point}: {child.finish()}"
    child.release(sig)
    code, _, err = child.finish()
    return code, [line for line in err.splitlines() if line.strip()], err


def _assert_untouched(tmp_path: Path, old=OLD) -> None:
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(old)  # no partial file left
    for name, data in old.items():
        assert (tmp_path / name).read_bytes() == data


def _assert_replaced(tmp_path: Path, old=OLD) -> None:
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(old)
    for name, data in old.items():
        assert (tmp_path / name).read_bytes() != data and (tmp_path / name).stat().st_size > 1000


@pytest.mark.parametrize(
    ("sig", "code"),
    [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)],
)
def test_signal_during_run_cleans_up(tmp_path, sig, code):
    rc, lines, err = _signal_at(tmp_path, "pipeline", sig)
    assert rc == code, err
    assert len(lines) == 1 and "no output was replaced" in lines[0] and "Traceback" not in err, err
    _assert_untouched(tmp_path)


@pytest.mark.parametrize(
    "sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)]
)
def test_signal_during_commit_finishes(tmp_path, sig):
    """Between the renames of the recording and of the scene file: both are replaced, exit 0."""
    rc, lines, err = _signal_at(tmp_path, "commit", sig)
    assert rc == 0, err
    assert len(lines) == 1 and "finished" in lines[0] and signal.Signals(sig).name in lines[0], err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    _assert_replaced(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_after_commit_finishes(tmp_path, sig):
    rc, lines, err = _signal_at(tmp_path, "after-commit", sig)
    assert rc == 0 and len(lines) == 1 and "finished" in lines[0], err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    _assert_replaced(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_just_before_commit_replaces_nothing(tmp_path, sig, code):
    rc, lines, err = _signal_at(tmp_path, "before-commit", sig)
    assert rc == code and len(lines) == 1 and "Traceback" not in err, err
    _assert_untouched(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_batch_without_ray_reports_the_signal(tmp_path, sig, code):
    argv = ["--quiet", "batch", ROOM, "--out-dir", "scenes", "--no-ray", "--encoder", "demo"]
    rc, lines, err = _signal_at(tmp_path, "batch-recording", sig, argv=argv, old={})
    assert rc == code and len(lines) == 1 and "Traceback" not in err, err
    left = sorted(p.name for p in (tmp_path / "scenes").iterdir())
    assert left == ["batch_summary.json"], left  # the report of what was done, no partial file
