"""`search3d-rec app`'s page without a browser (FastAPI's test client): answers equal `query --json`'s,
questions are length- and rate-limited, markup is never interpreted, the page takes no paths, requests
must name this host and come from this page; the best-view crops cut the hit out of the recording's frames
and out of the re-opened input alike. The browser test is `test_app_browser.py` (slow)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from search3d_rec.cli import main
from search3d_rec.cli.session import QuerySession, Settings
from search3d_rec.cli.webapp.crops import BestViewCrops, InputSource, RecordingSource, ViewFrame, visible_box
from search3d_rec.cli.webapp.limits import RateLimiter
from search3d_rec.cli.webapp.server import create_app


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture(scope="module")
def scene(small_scene):
    from search3d_rec.scenefile import load_scene

    return load_scene(small_scene["scene"])


@pytest.fixture(scope="module")
def crops(scene, small_scene):
    return BestViewCrops(scene, RecordingSource(str(small_scene["recording"])))


def make_client(scene, crops=None, **kw):
    from search3d_rec.encoders import get_encoder

    session = QuerySession(scene, get_encoder("demo"), Settings())
    return TestClient(create_app(session, crops=crops, **kw), base_url="http://127.0.0.1:8765"), session


def ask(client, query, **kw):
    return client.post("/api/query", json={"query": query, **kw})


def test_answers_equal_query_json(scene, small_scene, crops, capsys):
    client, _ = make_client(scene, crops)
    for query, level in (("wooden", "auto"), ("chair", "object"), ("seat of the chair", "segment")):
        r = ask(client, query, level=level, top=5)
        assert r.status_code == 200, r.text
        answer = r.json()
        capsys.readouterr()
        assert main(["query", str(small_scene["scene"]), "--query", query, "--json", "--level", level,
                     "--top", "5"]) == 0
        expected = json.loads(capsys.readouterr().out)[0]
        assert answer["target"] == expected["target"]
        keep = ("rank", "kind", "id", "object_id", "score")
        assert [{k: h[k] for k in keep} for h in answer["hits"]] == [{k: h[k] for k in keep} for h in expected["hits"]]
        assert all(h["crop"] == f"/api/crop/{h['kind']}/{h['id']}" for h in answer["hits"] if h["view_frame"] >= 0)
    assert [ask(client, "lamp").json()["index"], ask(client, "lamp").json()["index"]] == [3, 4]


def test_page_is_escaped_and_locked_down(scene):
    client, _ = make_client(scene, title="<script>alert(1)</script> room")
    page = client.get("/")
    assert page.status_code == 200
    assert "&lt;script&gt;alert(1)&lt;/script&gt; room" in page.text and "<script>alert(1)" not in page.text
    csp = page.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "unsafe-inline" not in csp.split("script-src")[1].split(";")[0]
    assert page.headers["x-content-type-options"] == "nosniff"
    js = client.get("/static/app.js").text
    assert "innerHTML" not in js and "textContent" in js  # every text is inserted as text
    refused = ask(client, "<script>window.pwned=1</script> chair")
    assert refused.status_code == 400 and "'script'" in refused.json()["error"]


def test_limits_and_no_paths(scene, small_scene):
    clock = Clock()
    client, session = make_client(scene, limiter=RateLimiter(rate=1.0, capacity=2, clock=clock))
    assert ask(client, "chair").status_code == 200
    assert ask(client, "x" * 501).status_code == 413  # counts against the rate too
    limited = ask(client, "chair")
    assert limited.status_code == 429 and "too many questions" in limited.json()["error"]
    clock.now += 1.0
    assert ask(client, "chair").status_code == 200
    clock.now += 10
    assert client.post("/api/query", json={"query": "chair", "scene": str(small_scene["scene"])}).status_code == 422
    assert client.post("/api/query", json={"query": "chair", "top": 1000}).status_code == 422
    assert client.post("/api/query", json={"query": "chair", "level": "../etc"}).status_code == 422
    assert client.post("/api/query", content=b"x" * 20000,
                       headers={"content-type": "application/json"}).status_code == 413
    assert client.get("/api/crop/object/0").status_code == 404  # no crop source given
    assert client.get("/api/crop/file/0").status_code == 422
    assert client.get("/viewer/index.html").status_code == 404  # no viewer
    assert client.get("/viewer/..%2F..%2Fetc%2Fpasswd").status_code == 404
    assert session.next_index == 2  # refused and limited questions were not recorded


def test_requests_must_name_this_host_and_come_from_this_page(scene):
    client, _ = make_client(scene)
    assert client.get("/", headers={"host": "attacker.example"}).status_code == 400  # DNS rebinding
    foreign = client.post("/api/query", json={"query": "chair"}, headers={"origin": "http://attacker.example"})
    assert foreign.status_code == 403
    same = client.post("/api/query", json={"query": "chair"}, headers={"origin": "http://127.0.0.1:8765"})
    assert same.status_code == 200


def test_crops_from_the_recording_and_from_the_input_agree(scene, crops):
    import cv2

    assert crops.available
    views = scene.views
    hits = [("object", k) for k in range(scene.hierarchy.num_objects)]
    hits += [("segment", k) for k in range(scene.hierarchy.num_segments)]
    from_input = InputSource(scene.provenance["input"], scene.provenance["loader"])
    compared = 0
    h = scene.hierarchy
    for kind, item in hits:
        index = crops.view_frame(kind, item)
        assert index == int((views.object_frame if kind == "object" else views.segment_frame)[item])
        if index < 0:
            assert crops.crop(kind, item) is None
            continue
        jpeg = crops.crop(kind, item)
        ids = h.object_ids if kind == "object" else h.segment_ids
        points = scene.mesh.vertices[ids == item]
        a = visible_box(points, crops.source.frame(index))
        b = visible_box(points, from_input.frame(index))
        if kind == "segment" and jpeg is None:  # a segment hidden in its object's views has its object's
            assert a is None and b is None  # best view, where none of it is in the picture
            continue
        assert jpeg is not None, (kind, item)
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape[0] >= 8 and image.shape[1] >= 8 and image.std() > 3  # a picture, not a flat patch
        assert a is not None and b is not None
        assert np.abs(np.subtract(a, b)).max() <= 6, (kind, item, a, b)  # JPEG/mm-PNG vs the exact frame
        compared += 1
    assert compared >= scene.hierarchy.num_objects + scene.hierarchy.num_segments // 2


def test_visible_box_projects_and_drops_hidden_points():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    frame = ViewFrame(np.zeros((80, 100, 3), np.uint8), np.full((80, 100), 2.0, np.float32), K, np.eye(4))
    square = np.array([[x, y, 2.0] for x in np.linspace(-0.2, 0.2, 5) for y in np.linspace(-0.1, 0.1, 5)])
    hidden = square + [0.5, 0.0, 1.0]  # behind the surface the depth sees, projected right of the square
    box = visible_box(np.concatenate([square, hidden]), frame)  # u 40..60, v 35..45 (padded to 24 px high)
    assert box == (int(40 - 0.12 * 20), 35 - 7, int(60 + 0.12 * 20 + 1), 45 + 7 + 1)
    frame.depth[:] = 0  # no depth: every projected point counts
    assert visible_box(np.concatenate([square, hidden]), frame)[2] > 70
    assert visible_box(square - [0.0, 0.0, 3.0], frame) is None  # behind the camera


def test_app_options_are_checked_before_anything_starts(small_scene, capsys):
    import socket

    scene = str(small_scene["scene"])
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cases = [
            (["--port", str(port)], "cannot be used"),
            (["--port", "9100", "--viewer-port", "9100"], "must be different ports"),
            (["--host", "no-such-host.invalid"], "not an address of this machine"),
            (["--port", "70000"], "between 1 and 65535"),
            (["--recording", "/no/such/run.rrd"], "not found"),
            (["--rate", "0"], "--rate must be a positive"),
        ]
        for argv, fragment in cases:
            assert main(["app", scene, *argv]) == 2, argv
            err = capsys.readouterr().err
            assert fragment in err and len(err.strip().splitlines()) == 1, (argv, err)


def test_another_host_needs_host_and_warns(small_scene, monkeypatch, capsys):
    import socket

    from search3d_rec.cli import app

    served = {}
    monkeypatch.setattr(app, "serve", lambda args, session, crops, viewer, title: served.update(host=args.host))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["app", str(small_scene["scene"]), "--no-viewer", "--port", str(port)]) == 0
    assert "open to every machine" not in capsys.readouterr().err and served["host"] == "127.0.0.1"
    assert main(["app", str(small_scene["scene"]), "--no-viewer", "--port", str(port), "--host", "0.0.0.0"]) == 0
    assert "--host 0.0.0.0: the page and the viewer's stream are open to every machine" in capsys.readouterr().err
