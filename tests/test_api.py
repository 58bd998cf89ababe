"""The public API: `from search3d_rec import ...` works lazily, and the notebook example runs on it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from stand_ins import HashEncoder

import search3d_rec
from loaders import open_scan

ROOT = Path(__file__).resolve().parents[1]


def test_importing_a_submodule_does_not_load_the_pipeline():
    code = "import sys, search3d_rec.arrays; print('search3d_rec.pipeline' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_every_public_name_resolves_and_is_documented():
    for name in search3d_rec.__all__[1:]:
        value = getattr(search3d_rec, name)
        assert value.__doc__, name
    with pytest.raises(AttributeError):
        search3d_rec.no_such_name  # noqa: B018


def test_search_on_a_result_and_on_its_scene_file(tmp_path):
    from search3d_rec import PipelineConfig, load_scene, run_pipeline, search

    encoder = HashEncoder()
    scan = open_scan("synthetic:small?seed=1&frames=6")
    result = run_pipeline(scan, PipelineConfig(), encoder=encoder, scene_out=str(tmp_path / "s.s3d"))
    live = search(result, ["seat of the chair", "wooden"], encoder=encoder, top=3)
    saved = search(load_scene(tmp_path / "s.s3d"), ["seat of the chair", "wooden"], encoder=encoder, top=3)
    assert [r.query for r in live] == ["seat of the chair", "wooden"]
    for a, b in zip(live, saved, strict=True):
        assert [h.id for h in a.hits] == [h.id for h in b.hits]
        np.testing.assert_allclose([h.score for h in a.hits], [h.score for h in b.hits], atol=2e-3)
    with pytest.raises(search3d_rec.InputError, match="pipeline result"):
        search("not a scene", "chair", encoder=encoder)


def test_notebook_example_runs(capsys):
    from search3d_rec.encoders.demo import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip("demo encoder weights not present")
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import notebook_api
    finally:
        sys.path.pop(0)
    notebook_api.main(["--room", "synthetic:small?seed=1&frames=6"])
    out = capsys.readouterr().out
    assert "objects" in out and "'table' → object" in out


def test_segment_crop_expansion_is_a_config_parameter_stored_in_the_scene(tmp_path):
    from search3d_rec import PipelineConfig, load_scene, run_pipeline

    encoder = HashEncoder()
    scan = open_scan("synthetic:small?seed=1&frames=6")
    base = run_pipeline(scan, PipelineConfig(merge=False), encoder=encoder)
    wide = run_pipeline(
        scan,
        PipelineConfig(merge=False, segment_crop_expand=0.4),
        encoder=encoder,
        scene_out=str(tmp_path / "w.s3d"),
    )
    assert not np.allclose(base.hierarchy.segment_features, wide.hierarchy.segment_features)
    assert load_scene(tmp_path / "w.s3d").params["segment_crop_expand"] == 0.4


def test_cli_options_override_the_config_only_when_given():
    from search3d_rec.cli import build_parser
    from search3d_rec.cli.common import pipeline_config
    from search3d_rec.pipeline import PipelineConfig

    parser = build_parser()
    assert pipeline_config(parser.parse_args(["run", "synthetic"])) == PipelineConfig()
    args = parser.parse_args(["run", "synthetic", "--frame-step", "2", "--no-merge", "--mode", "max"])
    assert pipeline_config(args) == PipelineConfig(frame_step=2, merge=False, search_mode="max")
