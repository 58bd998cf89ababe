"""`view`: the viewer it starts listens on 127.0.0.1 only and is stopped again when opening the recording
fails; recordings it cannot use are refused before any viewer starts."""

from __future__ import annotations

import os
import socket

import psutil
import pytest

from search3d_rec.cli import view
from search3d_rec.errors import InputError


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return any(
        p.status() != psutil.STATUS_ZOMBIE for p in psutil.process_iter() if _pgid(p.pid) == pgid
    )


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return None


def _started_viewer(port: int):
    try:
        return view.start_viewer(port, headless=True)
    except InputError as err:
        pytest.skip(f"no headless viewer on this machine: {err}")


def test_viewer_binds_loopback_only(tmp_path):
    port = _free_port()
    proc, log = _started_viewer(port)
    try:
        group = [p for p in psutil.process_iter() if _pgid(p.pid) == proc.pid]
        addresses = {
            c.laddr.ip
            for p in group
            for c in p.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN and c.laddr.port == port
        }
        assert addresses == {"127.0.0.1"}, addresses
    finally:
        view.stop_viewer(proc)
        log.close()
    assert not _group_alive(proc.pid)


def test_viewer_is_stopped_when_opening_fails(tmp_path, monkeypatch):
    from rerun.experimental import ViewerClient

    proc, log = _started_viewer(_free_port())  # skips without a headless viewer
    view.stop_viewer(proc)
    log.close()
    started = []
    real_start = view.start_viewer

    def start(port, headless):
        started.append(real_start(port, headless))
        return started[-1]

    def refuse(url):
        raise ConnectionError("the viewer refused the recording")

    monkeypatch.setattr(view, "start_viewer", start)
    monkeypatch.setattr(ViewerClient, "connect", staticmethod(refuse))
    with pytest.raises(InputError, match="could not open"):
        view.open_at_frame(str(tmp_path / "x.rrd"), 0, port=_free_port(), headless=True)
    proc = started[0][0]
    assert proc.poll() is not None and not _group_alive(proc.pid)


def test_unusable_recordings_are_refused_before_a_viewer_starts(tmp_path):
    (tmp_path / "empty.rrd").write_bytes(b"")
    (tmp_path / "junk.rrd").write_bytes(os.urandom(4096))
    for name in ("empty.rrd", "junk.rrd"):
        with pytest.raises(InputError, match="not a readable Rerun recording"):
            view.frame_range(str(tmp_path / name))
