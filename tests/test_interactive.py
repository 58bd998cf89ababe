"""`query --interactive` in a real pseudo-terminal (pexpect): three questions, a `:level` change, an
unknown word and a Ctrl-C; the printed tables equal `query --json`'s answers, and the session's recording
holds one entry per answered question on the `query` timeline. The session logic, the completer and the
piped (no terminal) mode are tested directly."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pexpect
import pytest

from search3d_rec.cli import main

ROOT = Path(__file__).resolve().parents[1]
PROMPT = r"query \[[a-z]+, [a-z]+, top \d+\]>"
TABLE_END = r"└[─┴]+┘"
ANSI = re.compile(r"\x1b(\[[0-9;?]*[A-Za-z]|\][^\x07]*\x07|[()][A-Z0-9]|[=>])")
ROW = re.compile(r"│\s*(\d+)\s*│\s*(object|segment)\s*│\s*(\d+)\s*│\s*(\d+)\s*│\s*(-?\d+\.\d+)\s*│")


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "PROMPT_TOOLKIT_NO_CPR": "1", "TERM": "xterm",
            "RERUN_ANALYTICS": "0", "COLUMNS": "160"}


def reference(scene: Path, query: str, *extra: str, capsys) -> list[tuple]:
    """`query --json`'s hits as (rank, kind, id, object, score to 4 places), rank 1-based like the table."""
    capsys.readouterr()
    assert main(["query", str(scene), "--query", query, "--json", *extra]) == 0
    hits = json.loads(capsys.readouterr().out)[0]["hits"]
    return [(h["rank"] + 1, h["kind"], h["id"], h["object_id"], f"{h['score']:.4f}") for h in hits]


def table_rows(text: str) -> list[tuple]:
    clean = ANSI.sub("", text)
    return [(int(a), b, int(c), int(d), e) for a, b, c, d, e in ROW.findall(clean)]


def query_timeline(rrd: Path) -> dict[str, list[int]]:
    """entity → the `query` values its rows carry, for the query entities."""
    from rerun.chunk import RrdReader

    values: dict[str, list[int]] = {}
    for chunk in RrdReader(str(rrd)).stream():
        if not chunk.entity_path.startswith("/world/queries"):
            continue
        batch = chunk.to_record_batch()
        if "query" in batch.schema.names:
            column = batch.column(batch.schema.names.index("query")).to_pylist()
            values.setdefault(chunk.entity_path, []).extend(column)
    return values


def texts_of(rrd: Path) -> list[str]:
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(rrd)).stream():
        if chunk.entity_path == "/world/queries/text":
            batch = chunk.to_record_batch()
            out += [t for row in batch.column(batch.schema.names.index("TextDocument:text")).to_pylist()
                    for t in row]
    return out


def test_prompt_in_a_pseudo_terminal(small_scene, tmp_path, capsys):
    scene, rrd = small_scene["scene"], tmp_path / "session.rrd"
    child = pexpect.spawn(sys.executable, ["-m", "search3d_rec.cli", "query", str(scene), "--interactive",
                                           "--out", str(rrd)],
                          env=_env(), dimensions=(60, 160), encoding="utf-8", timeout=180)
    try:
        child.expect(r"vocabulary words; :help")
        child.expect(PROMPT)

        def ask(line: str, until: str = TABLE_END) -> str:
            child.send(line + "\r")
            child.expect(until)
            printed = child.before + child.after
            child.expect(PROMPT)
            return printed

        wooden = ask("wooden")
        child.send("half typed")
        child.send("\x03")  # Ctrl-C clears the line, the session goes on
        child.expect(PROMPT)
        chair = ask("chair")
        level = ask(":level object", r"level: object")
        seat = ask("seat of the armchair")
        refused = ask("blorp chair", r"error: [^\r\n]+")
        child.sendcontrol("d")  # Ctrl-D ends the session
        child.expect(pexpect.EOF)
    finally:
        child.close()
    assert child.exitstatus == 0, ANSI.sub("", child.before or "")

    assert table_rows(wooden) == reference(scene, "wooden", capsys=capsys)
    assert "'wooden' (segment level)" in ANSI.sub("", wooden)
    assert table_rows(chair) == reference(scene, "chair", capsys=capsys)
    assert "'chair' (object level)" in ANSI.sub("", chair)  # not 'half typedchair'
    assert "level: object" in level
    assert table_rows(seat) == reference(scene, "seat of the armchair", "--level", "object", capsys=capsys)
    assert "'seat of the armchair' (object level)" in ANSI.sub("", seat)
    assert "'blorp'" in refused and "demo encoder does not know" in refused and "chair'" not in refused
    assert all(table_rows(t) for t in (wooden, chair, seat))

    timeline = query_timeline(rrd)  # committed at Ctrl-D; the refused question took no entry
    for entity in ("/world/queries/text", "/world/queries/ranking", "/world/queries/results"):
        assert sorted(timeline[entity]) == [0, 1, 2], (entity, timeline[entity])
    assert texts_of(rrd) == ["wooden", "chair", "seat of the armchair"]
    assert not list(tmp_path.glob(".*partial"))


def test_piped_session_prints_json_lines_and_commits_the_recording(small_scene, tmp_path):
    rrd = tmp_path / "piped.rrd"
    lines = b"wooden\n:top 3\n:mode max\nseat of the chair\n:level sideways\n\xff\xfe chair\n:help\nchair\n:quit\nlamp\n"
    proc = subprocess.run([sys.executable, "-m", "search3d_rec.cli", "query", str(small_scene["scene"]),
                           "--interactive", "--json", "--out", str(rrd)],
                          input=lines, capture_output=True, env=_env(), timeout=180)
    proc.stdout, proc.stderr = proc.stdout.decode(), proc.stderr.decode()
    assert proc.returncode == 0, proc.stderr
    answers = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    # undecodable bytes are read as U+FFFD (punctuation to the demo encoder); nothing after :quit
    assert [a["query"] for a in answers] == ["wooden", "seat of the chair", "\ufffd\ufffd chair", "chair"]
    assert [a["index"] for a in answers] == [0, 1, 2, 3]
    assert len(answers[0]["hits"]) == 10 and len(answers[1]["hits"]) == 3
    assert "unknown level 'sideways'" in proc.stderr
    assert ":level" in proc.stdout and ":quit" in proc.stdout  # :help
    assert sorted(query_timeline(rrd)["/world/queries/text"]) == [0, 1, 2, 3]


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--interactive", "--connect", "http://example.org/"], "not a viewer address"),
        (["--spawn", "--query", "chair"], "add --interactive"),
        ([], "--interactive to ask"),
        (["--interactive", "--spawn", "--port", "0"], "--port must be between"),
        (["--interactive", "--connect", "rerun+http://127.0.0.1:9/proxy"], "no viewer at"),
    ],
)
def test_bad_session_options_are_one_line(small_scene, argv, fragment, capsys):
    assert main(["query", str(small_scene["scene"]), *argv]) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1


def test_run_interactive_refuses_serve(tmp_path, capsys):
    argv = ["run", "synthetic:small?seed=1&frames=2", "--interactive", "--serve", "--out", str(tmp_path / "r.rrd"),
            "--scene-out", str(tmp_path / "r.s3d")]
    assert main(argv) == 2
    assert "with --interactive use --spawn or --connect" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_session_commands_and_settings(small_scene):
    from search3d_rec.cli.session import QuerySession, Settings
    from search3d_rec.encoders import get_encoder
    from search3d_rec.errors import InputError
    from search3d_rec.scenefile import load_scene

    class Recorder:
        def __init__(self):
            self.calls = []

        def answer(self, index, result, mesh, hierarchy):
            self.calls.append((index, result.query))

    rec = Recorder()
    session = QuerySession(load_scene(small_scene["scene"]), get_encoder("demo"), Settings(top=4), recorder=rec,
                           first_index=5, max_chars=20)
    assert session.handle(":level segment").message == "level: segment"
    assert session.handle(":top").message == "top is 4"
    answer = session.handle("chair").answer
    assert answer.index == 5 and answer.result.target == "segment" and len(answer.result.hits) == 4
    assert answer.timings_ms["total"] >= answer.timings_ms["encode"] >= 0
    for bad in (":top 0", ":top many", ":mode median", ":frobnicate", "blorp", "x" * 21, "   ."):
        with pytest.raises(InputError):
            session.handle(bad)
    assert session.settings == Settings("segment", "avg", 4)  # a refused change changes nothing
    assert session.handle(":quit").quit and session.handle("").answer is None
    assert rec.calls == [(5, "chair")]
    assert "wooden" in session.vocabulary()


def test_completer_offers_vocabulary_and_commands():
    from prompt_toolkit.document import Document

    from search3d_rec.cli.prompt import make_completer

    completer = make_completer(["wood", "wooden", "chair", "seat"])

    def offered(text):
        return [c.text for c in completer.get_completions(Document(text), None)]

    assert offered("seat of the woo") == ["wood", "wooden"]
    assert offered("Cha") == ["chair"]
    assert offered(":le") == [":level"]
    assert offered(":level se") == ["segment"]
    assert offered(":mode ") == ["avg", "max", "segment"]


def test_run_interactive_answers_after_the_pipeline(tmp_path):
    from conftest import SMALL_ROOM

    scene = tmp_path / "r.s3d"
    proc = subprocess.run([sys.executable, "-m", "search3d_rec.cli", "run", SMALL_ROOM, "--encoder", "demo",
                           "--query", "wooden", "--out", "", "--scene-out", str(scene), "--interactive"],
                          input="chair\n", capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert scene.exists()  # the run's files are complete before the prompt opens
    titles = re.findall(r"'([a-z ]+)' \((object|segment) level\)", proc.stdout)
    assert titles == [("wooden", "segment"), ("chair", "object")]


def test_connect_streams_each_answer_to_a_running_viewer(small_scene, tmp_path):
    """`--connect URL`: the answers reach the viewer's gRPC endpoint (here the rerun-sdk's own server,
    saving what it receives), one entry per answered question on the `query` timeline."""
    import socket
    import time

    from recorders.rerun.live import viewer_binary

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    saved = tmp_path / "received.rrd"
    server = subprocess.Popen([viewer_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                               "--save", str(saved)], env=_env(), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert time.monotonic() < deadline and server.poll() is None, "the viewer's server did not start"
            time.sleep(0.2)
        proc = subprocess.run([sys.executable, "-m", "search3d_rec.cli", "query", str(small_scene["scene"]),
                               "--interactive", "--json", "--connect", f"rerun+http://127.0.0.1:{port}/proxy"],
                              input="wooden\nblorp\nchair\n", capture_output=True, text=True, env=_env(),
                              timeout=180)
        assert proc.returncode == 0, proc.stderr
    finally:
        server.terminate()
        server.wait(timeout=30)
    assert sorted(query_timeline(saved)["/world/queries/text"]) == [0, 1]
    assert texts_of(saved) == ["wooden", "chair"]
