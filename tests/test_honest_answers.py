"""The offline demo encoder says, once, that its scores mean nothing on imagery that is not a procedural room."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from search3d_rec.pipeline import DEMO_NOTE, honesty_notes, is_procedural


def test_real_recording_gets_the_note(redwood_dir, caplog):
    from loaders import open_scan

    scan = open_scan(str(redwood_dir))
    assert not is_procedural(scan)
    with caplog.at_level("INFO", logger="search3d_rec"):
        assert honesty_notes(scan, SimpleNamespace(name="demo")) == [DEMO_NOTE]
    assert caplog.text.count("not meaningful") == 1
    assert honesty_notes(scan, SimpleNamespace(name="siglip:google/siglip-base-patch16-224")) == []


def test_procedural_rooms_and_their_exports_do_not(tmp_path):
    from loaders import open_scan
    from loaders.export.scan_folder import export_scan_folder

    scan = open_scan("synthetic:small?seed=1&frames=2&width=32&height=24&objects=1")
    assert is_procedural(scan) and honesty_notes(scan, SimpleNamespace(name="demo")) == []
    folder = export_scan_folder(scan, tmp_path / "room", include_mesh=False)
    assert is_procedural(open_scan(str(folder)))


def test_recording_summary_carries_the_note(tmp_path):
    from recorders.rerun import RerunRecorder

    rec = RerunRecorder(tmp_path / "r.rrd")
    rec.on_note(DEMO_NOTE)
    assert "not meaningful" in rec.summary().split("| stage")[0]
    rec.close()


@pytest.mark.slow
def test_run_summary_on_a_real_recording_says_so(redwood_dir, tmp_path):
    from corpus.harness import call_cli

    code, out, err = call_cli(
        [
            "run",
            str(redwood_dir),
            "--encoder",
            "demo",
            "--max-frames",
            "3",
            "--out",
            "",
            "--scene-out",
            "",
            "--query",
            "sofa",
        ],
        tmp_path,
        seconds=600,
    )
    assert code == 0, err
    assert "note: the offline demo encoder" in out
    assert err.count("not meaningful") == 1  # the INFO line, once
