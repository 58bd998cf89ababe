"""`search3d-rec app` in a real browser: Debian's Chromium driven by Playwright (the system browser, no
browser download; software WebGL through SwiftShader). A question typed and sent with Enter shows
`query --json`'s top hit in the table's first row; a question holding a script tag is shown as text and
runs nothing; the embedded Rerun web viewer draws the scene (its 3D view is not blank); nothing is
fetched from outside this machine; Ctrl-C stops the page and its viewer.

Slow (the viewer's 43 MB of wasm compile in a software renderer): `pytest -m slow tests/test_app_browser.py`.
Set S3D_APP_SCREENSHOT=path.png to keep the page's screenshot (docs/app_page.png is made that way).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from search3d_rec.cli import main

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("S3D_CHROMIUM", "/usr/bin/chromium")
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-default-apps",
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
LOCAL = ("http://127.0.0.1", "data:", "blob:", "about:")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_until(check, timeout: float, what: str, interval: float = 0.5):
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not within {timeout:.0f} s")
        time.sleep(interval)


def drawn(png: bytes) -> bool:
    """True when the picture shows a rendered scene: many colours with real contrast, not a flat canvas."""
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    colours = np.unique(pixels.reshape(-1, 3) // 8, axis=0)
    return len(colours) > 150 and float(pixels.std()) > 20


@pytest.fixture
def app(small_scene):
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing: `apt-get install chromium` (.ci/run does)")
        pytest.skip(f"no system Chromium at {CHROMIUM}")
    pytest.importorskip("playwright")
    ports = {"--port": free_port(), "--viewer-port": free_port(), "--web-viewer-port": free_port()}
    argv = [sys.executable, "-m", "search3d_rec.cli", "app", str(small_scene["scene"]),
            "--recording", str(small_scene["recording"])]
    for flag, port in ports.items():
        argv += [flag, str(port)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RERUN_ANALYTICS": "0"}
    log = open(small_scene["scene"].parent / f"app-{ports['--port']}.log", "w+")  # noqa: SIM115
    proc = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: listening(ports["--port"]) or proc.poll() is not None, 120, "the page")
        assert proc.poll() is None, open(log.name).read()
        yield {"url": f"http://127.0.0.1:{ports['--port']}/", "proc": proc, "ports": ports, "log": log.name}
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # Ctrl-C: the normal way to stop the page
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


def test_page_in_a_real_browser(app, small_scene, tmp_path, capsys):
    from playwright.sync_api import sync_playwright

    capsys.readouterr()
    assert main(["query", str(small_scene["scene"]), "--query", "wooden", "--json"]) == 0
    top = json.loads(capsys.readouterr().out)[0]["hits"][0]

    outside, dialogs = [], []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 800})
            page.on("request", lambda r: None if r.url.startswith(LOCAL) else outside.append(r.url))
            page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
            page.goto(app["url"] + "?renderer=webgl")

            page.fill("#query", "wooden")
            page.press("#query", "Enter")
            page.wait_for_selector("#hits tbody tr", timeout=60_000)
            first = [c.inner_text().strip() for c in page.query_selector_all("#hits tbody tr:first-child td")]
            assert first[:5] == ["1", top["kind"], str(top["id"]), str(top["object_id"]), f"{top['score']:.4f}"]
            assert page.query_selector("#hits tbody tr:first-child img") is not None  # its best-view crop

            markup = '<script>window.__pwned = 1</script><img src=x onerror="window.__pwned = 2"> chair'
            page.fill("#query", markup)
            page.press("#query", "Enter")
            page.wait_for_selector("#status.error", timeout=60_000)
            assert markup in page.inner_text("#answer-title")  # shown as text
            assert "'script'" in page.inner_text("#status")  # the refused words are named
            assert page.evaluate("window.__pwned") is None
            assert page.evaluate("document.querySelectorAll('#ask script, #ask img[src=x]').length") == 0

            page.fill("#query", "seat of the chair")
            page.press("#query", "Enter")
            page.wait_for_selector("#answer-title:has-text('seat of the chair')", timeout=60_000)

            frame = page.query_selector("#viewer").bounding_box()
            view = {"x": frame["x"] + 0.03 * frame["width"], "y": frame["y"] + 0.15 * frame["height"],
                    "width": 0.5 * frame["width"], "height": 0.7 * frame["height"]}  # the viewer's 3D view
            wait_until(lambda: drawn(page.screenshot(clip=view)), 300, "the viewer's 3D view", interval=5)
            time.sleep(3)  # let the viewer finish its frame before the kept screenshot (not an assertion)
            shot = tmp_path / "app.png"
            page.screenshot(path=str(shot))
            if os.environ.get("S3D_APP_SCREENSHOT"):
                shutil.copy(shot, os.environ["S3D_APP_SCREENSHOT"])
            assert drawn(shot.read_bytes())
        finally:
            browser.close()
    assert not dialogs
    assert not outside, outside  # the page and its viewer fetch nothing from outside this machine

    proc = app["proc"]
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 0, open(app["log"]).read()
    wait_until(lambda: not listening(app["ports"]["--viewer-port"]), 30, "the viewer stopping")
