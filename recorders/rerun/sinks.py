"""Where a recording goes: a file written under a temporary name, a loopback gRPC server, a spawned viewer,
or a viewer (or gRPC proxy) already running at a `rerun+http://` address.

The file sink writes the temporary name (`search3d_rec.atomic.temp_name`) next to the requested path;
`finish()` renames it into place only after the stream was flushed and disconnected, so a reader never
sees a half-written `.rrd`.

Rerun's `FileSink` is given the write end of a pipe, and a thread of this process copies what comes out of
it into the file. When the disk is full, Rerun's own file writer logs two lines, then blocks every later
`flush()` and the interpreter's exit; through the pipe Rerun never fails, and the copying thread keeps the
first write error (`OSError`, disk full and the like), which `finish()` raises in the caller.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from search3d_rec.atomic import fsync_file, temp_name

CHUNK = 1 << 20  # bytes read from the pipe at a time
JOIN_S = 120.0  # how long `close` waits for the copying thread after Rerun closed its end


class PipedFile:
    """A file Rerun writes through a pipe (see the module doc): `sink_path` for `FileSink`, `close()` after
    the stream was disconnected, which raises the first write error."""

    def __init__(self, path: Path, shown: Path) -> None:
        self.path, self.shown = path, shown
        self.error: OSError | None = None
        self._file = open(path, "wb")  # noqa: SIM115 (closed in close())
        self._read, self._write = os.pipe()
        self.sink_path = f"/dev/fd/{self._write}"
        self._thread = threading.Thread(target=self._copy, name="rrd-writer", daemon=True)
        self._thread.start()

    @staticmethod
    def available() -> bool:
        return os.path.isdir("/dev/fd") and sys.platform.startswith("linux")

    def _copy(self) -> None:
        while True:
            data = os.read(self._read, CHUNK)
            if not data:
                break
            if self.error is None:  # after a failure keep reading, so that Rerun is never blocked
                try:
                    self._file.write(data)
                except OSError as err:
                    self._fail(err)
        os.close(self._read)

    def _fail(self, err: OSError) -> None:
        if self.error is None:
            err.filename = str(self.shown)
            self.error = err

    def close(self) -> None:
        """Close this process's end of the pipe, wait for the copy, close the file; raise a write error."""
        if self._write >= 0:
            os.close(self._write)
            self._write = -1
        self._thread.join(JOIN_S)
        if self._thread.is_alive():
            self._fail(OSError(f"the recording writer did not finish within {JOIN_S:.0f} s"))
        try:
            self._file.close()
        except OSError as err:
            self._fail(err)
        if self.error is not None:
            raise self.error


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
            self.out = self.partial = self.viewer = self.server = self.piped = None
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
        self.piped: PipedFile | None = None
        sinks: list[Any] = []
        if self.partial is not None:
            self.partial.parent.mkdir(parents=True, exist_ok=True)
            if PipedFile.available():
                self.piped = PipedFile(self.partial, self.out or self.partial)
                sinks.append(rr.FileSink(self.piped.sink_path))
            else:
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
        """Complete the file (call after flush + disconnect; raises a write error such as a full disk) and
        rename it into place, unless the caller does."""
        if self.piped is not None:
            piped, self.piped = self.piped, None
            piped.close()
        if self.rename and self.partial is not None and self.partial.exists():
            fsync_file(self.partial)
            os.replace(self.partial, self.out)

    def discard(self) -> None:
        """Remove the temporary file of a recording that failed (call after disconnect)."""
        if self.piped is not None:
            piped, self.piped = self.piped, None
            try:
                piped.close()
            except OSError:
                pass
        if self.partial is not None:
            self.partial.unlink(missing_ok=True)


def partial_path(out: Path) -> Path:
    """The temporary name a recording is written to before it is complete (hidden, per process)."""
    return temp_name(out, "partial")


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
