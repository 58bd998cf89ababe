"""Ctrl-C and SIGTERM during `run`: exit 130 / 143 with one line, no partial file, old outputs intact."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOM = "synthetic:small?seed=1&frames=6&width=64&height=48&objects=2"
ROOT = Path(__file__).resolve().parents[1]


def _interrupt_run(tmp_path: Path, sig: int) -> tuple[int, str]:
    (tmp_path / "run.rrd").write_bytes(b"old recording")
    (tmp_path / "scene.s3d").write_bytes(b"old scene")
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    argv = [
        sys.executable,
        "-m",
        "search3d_rec.cli",
        "run",
        ROOM,
        "--encoder",
        "demo",
        "--quiet",
        "--out",
        "run.rrd",
        "--scene-out",
        "scene.s3d",
    ]
    child = subprocess.Popen(
        argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    partial = tmp_path / f".run.rrd.{child.pid}.partial"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and child.poll() is None:  # wait until the recording is being written
        if partial.exists() and partial.stat().st_size > 0:
            break
        time.sleep(0.05)
    assert child.poll() is None, f"finished before the signal: {child.communicate()}"
    child.send_signal(sig)
    _, err = child.communicate(timeout=120)
    return child.returncode, err


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_run_cleans_up(tmp_path, sig, code):
    rc, err = _interrupt_run(tmp_path, sig)
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == code, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd", "scene.s3d"]
    assert (tmp_path / "run.rrd").read_bytes() == b"old recording"
    assert (tmp_path / "scene.s3d").read_bytes() == b"old scene"
