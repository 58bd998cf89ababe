"""A live question-and-answer recording on a built scene: the scene's mesh and hierarchy once, then each
answer on the `query` timeline with the query tab's heatmap, boxes, ranking and scores (`queries.log_query`,
the same entities `query --out` writes), streamed to a viewer, a gRPC proxy and/or a file.

`WebViewerServer` runs the installed rerun-sdk's own web viewer (`rerun --serve-web`) on loopback: it hosts
the viewer's page and wasm over HTTP and a gRPC proxy that the session streams into and that buffers the
stream for viewers that connect later (a reloaded page sees every answer again).
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from recorders.colors import rgba32
from recorders.rerun import paths as P
from recorders.rerun.blueprint import live_query_blueprint
from recorders.rerun.queries import log_query
from recorders.rerun.recorder import RerunRecorder, _timed
from recorders.rerun.scene import id_colors, layer
from recorders.rerun.sinks import viewer_command, wait_for_port
from search3d_rec.gravity import Gravity
from search3d_rec.hierarchy import Hierarchy
from search3d_rec.scan import Mesh


def viewer_binary() -> str:
    """The viewer executable of the installed rerun-sdk (the binary itself rather than the `rerun` script
    that starts it, so that stopping it stops the viewer)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).with_name("rerun")
        if binary.is_file() and os.access(binary, os.X_OK):
            return str(binary)
    return viewer_command(0, connect=False)[0]


class LiveQueryRecorder(RerunRecorder):
    """RerunRecorder for a session of questions on one scene (layout: `blueprint.live_query_blueprint`)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._levels: dict = {}

    def _send_blueprint(self) -> None:
        if not self._blueprint_sent:
            self.rec.send_blueprint(live_query_blueprint(self._frame), make_active=True)
            self._blueprint_sent = True

    def show_scene(
        self, mesh: Mesh, hierarchy: Hierarchy, name: str = "", gravity: Gravity | None = None
    ) -> None:
        """The scene once (static): mesh, object colours and labelled boxes, segment colours. `gravity`:
        the run's estimate (default: estimated from the mesh, as `query --out` does)."""
        if name:
            self.rec.send_recording_name(name)
        self.on_geometry(mesh, "scene file", gravity=gravity)
        self.on_objects(mesh, hierarchy.object_ids)
        colors = id_colors(np.asarray(hierarchy.segment_ids), None)
        self.rec.log(P.SCENE, layer(P.SEGMENTS_LAYER, rgba32(colors)), static=True)
        self._info.update(objects=hierarchy.num_objects, segments=hierarchy.num_segments)
        self._log_input_doc()
        import pyarrow.compute  # noqa: F401 - the first answer's BarChart imports it (≈ 0.15 s): do it now

    @_timed
    def answer(self, index: int, result, mesh: Mesh, hierarchy: Hierarchy) -> None:
        """One answer at `query` = `index` on the query tab's entities (`queries.log_query`, as `on_query`;
        each answer replaces the previous one). The session's hierarchy is fixed, so the per-vertex lookup
        of each level is kept between answers. Network sinks are flushed every few ms by the SDK."""
        self._ensure_scene(mesh)
        self._at(stage=6, query=index)
        log_query(self.rec, result, mesh, hierarchy, self.rotation, levels=self._levels)

    def summary(self) -> str:
        """The session's own summary: what was asked, and the recorder's cost per event."""
        calls, secs = self.timings.get("answer", (0, 0.0))
        return (
            "# search3d-rec query session\n\n"
            f"answers: {int(calls)}, recording them took {secs * 1e3 / max(calls, 1):.2f} ms per answer"
        )


class WebViewerServer:
    """The rerun-sdk web viewer (`rerun --serve-web`) with its gRPC proxy, both bound to `host`.

    `allow_origin`: the page that embeds the viewer (its gRPC requests are cross-origin)."""

    def __init__(
        self, *, host: str = "127.0.0.1", grpc_port: int = 9877, web_port: int = 9090, allow_origin: str = ""
    ) -> None:
        self.host, self.grpc_port, self.web_port = host, int(grpc_port), int(web_port)
        exe = viewer_binary()
        argv = [
            exe, "--serve-web", "--bind", host, "--port", str(self.grpc_port),
            "--web-viewer-port", str(self.web_port), "--server-memory-limit", "512MiB",
        ]
        if allow_origin:
            argv += ["--cors-allow-origin", allow_origin]
        env = {**os.environ, "RERUN_ANALYTICS": "0"}
        self._log = tempfile.TemporaryFile()  # its messages, read back only when it fails to start
        self.process = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log, start_new_session=True, env=env
        )
        try:
            for port in (self.grpc_port, self.web_port):
                self._wait(port)
        except BaseException:
            self.stop()
            raise

    def _wait(self, port: int, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            if self.process.poll() is not None:
                self._log.seek(0)
                err = self._log.read().decode(errors="replace").strip().splitlines()
                raise RuntimeError(f"the Rerun web viewer exited: {(err or ['no message'])[-1][:200]}")
            try:
                wait_for_port(port, timeout=min(1.0, max(deadline - time.monotonic(), 0.1)))
                return
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.process.pid, sig)  # the group id is the viewer's pid (start_new_session)
        except ProcessLookupError:
            pass

    @property
    def grpc_url(self) -> str:
        """Where the session streams to (always through loopback: the proxy runs on this machine)."""
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str:
        return f"http://127.0.0.1:{self.web_port}"

    def stop(self) -> None:
        """End the viewer: its own process group (started here, in a session of its own), then wait."""
        if self.process.poll() is None:
            self._signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                self.process.wait(timeout=5)
        self._log.close()

    def __enter__(self) -> WebViewerServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

