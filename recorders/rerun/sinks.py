"""Where a recording goes: a file written under a temporary name, a loopback gRPC server, a spawned viewer,
or a viewer (or gRPC proxy) already running at a `rerun+http://` address.

The file sink writes `.<name>.<pid>.partial` next to the requested path; `finish()` renames it into place
only after the stream was flushed and disconnected, so a reader never sees a half-written `.rrd`.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb


class Sinks:
    """The sinks of one RecordingStream, with the blueprint sent to each of them."""

    def __init__(
        self,
        rec: rr.RecordingStream,
        out: str | os.PathLike | None,
        *,
        serve: bool = False,
        spawn: bool = False,
        port: int = 9876,
        blueprint: rrb.Blueprint | None = None,
        partial: str | os.PathLike | None = None,
        stdout: bool = False,
        connect: str | None = None,
    ) -> None:
        """`partial`: write to this temporary file and leave renaming it to the caller (who commits all of
        a command's outputs together); by default `finish()` renames it. `stdout`: write the recording to
        standard output (a Rerun data-loader plugin), and nowhere else. `connect`: also stream to the viewer
        or proxy at this `rerun+http://HOST:PORT/proxy` address."""
        if stdout:
            self.out = self.partial = self.viewer = self.server = None
            self.rename = False
            rec.stdout(default_blueprint=blueprint)
            return
        if out is None and not serve and not spawn and not connect:
            raise ValueError("RerunRecorder needs an output file, serve=True, spawn=True, connect=URL or stdout=True")
        self.out = Path(out) if out is not None else None
        self.rename = partial is None
        if partial is not None:
            self.partial: Path | None = Path(partial)
        else:
            self.partial = partial_path(self.out) if self.out is not None else None
        self.viewer: subprocess.Popen | None = None
        self.server: rr.GrpcServerSink | None = None
        sinks: list[Any] = []
        if self.partial is not None:
            self.partial.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.partial)))
        if serve:
            self.server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=port)
            sinks.append(self.server)
        if spawn:
            self.viewer = subprocess.Popen(viewer_command(port, connect=serve), start_new_session=True)
            if not serve:
                wait_for_port(port)
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        if connect:
            sinks.append(rr.GrpcSink(connect))
        rec.set_sinks(*sinks, default_blueprint=blueprint)

    @property
    def url(self) -> str | None:
        """The live server's address (loopback), when serving."""
        return self.server.uri if self.server is not None else None

    def finish(self) -> None:
        """Rename the finished file into place (call after flush + disconnect), unless the caller does."""
        if self.rename and self.partial is not None and self.partial.exists():
            os.replace(self.partial, self.out)

    def discard(self) -> None:
        """Remove the temporary file of a recording that failed (call after disconnect)."""
        if self.partial is not None:
            self.partial.unlink(missing_ok=True)


def partial_path(out: Path) -> Path:
    """The temporary name a recording is written to before it is complete (hidden, per process)."""
    return out.with_name(f".{out.name}.{os.getpid()}.partial")


def viewer_command(port: int, *, connect: bool) -> list[str]:
    """Argv of a native viewer on loopback: listening on `port`, or connecting to our server there."""
    exe = Path(sys.executable).with_name("rerun")
    argv = [str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")]
    if connect:
        return argv + ["--connect", f"rerun+http://127.0.0.1:{port}/proxy"]
    return argv + ["--bind", "127.0.0.1", "--port", str(port)]


def wait_for_port(port: int, timeout: float = 10.0) -> None:
    """Block until something listens on 127.0.0.1:`port` (a spawned viewer), or raise TimeoutError."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"no viewer listening on 127.0.0.1:{port} after {timeout:.0f} s")
