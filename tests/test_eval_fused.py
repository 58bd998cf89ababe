"""`search3d-rec eval synthetic --geometry fused`: the headline path's benchmark end to end on a small room."""

from __future__ import annotations

import argparse
import json

import pytest
from stand_ins import HashEncoder

from search3d_rec.cli import eval as eval_cli
from search3d_rec.errors import InputError


def _args(**kw) -> argparse.Namespace:
    base = dict(
        dataset="synthetic",
        seeds=[1],
        kind="small",
        frames=8,
        encoder="demo",
        objects="geometric",
        device="cpu",
        json=True,
        quiet=True,
        geometry="fused",
        sensor="kinect",
        poses="input",
        voxel=0.02,
        cache=None,
    )
    return argparse.Namespace(**{**base, **kw})


def test_fused_benchmark_end_to_end(capsys, tmp_path):
    assert eval_cli.run(_args(cache=str(tmp_path)), encoder=HashEncoder()) == 0
    doc = json.loads(capsys.readouterr().out)
    fused, given = doc["ours"], doc["given_mesh"]
    assert fused["setup"]["geometry"] == "fused" and given["setup"]["geometry"] == "given"
    for summary in (fused, given):
        assert 0.0 <= summary["proposals"]["recall50"] <= 1.0
        assert 0.0 <= summary["proposals"]["precision50"] <= 1.0
        assert summary["proposals"]["gt"] == 4  # the small room's objects, all carried to the fused mesh
        assert 0.0 <= summary["part"]["ap50"] <= 1.0
    assert given["proposals"]["recall50"] == 1.0  # separate meshes: the geometric backend is exact
    room = doc["fusion"]["rooms"][0]
    assert room["vertices"] > 10_000 and room["labelled"] > 0.95 and not room["cached"]
    assert list(tmp_path.glob("fused-*.npz"))  # cached for the next run
    # the table: both geometries side by side, the cache is used the second time
    assert eval_cli.run(_args(json=False, cache=str(tmp_path)), encoder=HashEncoder()) == 0
    out = capsys.readouterr().out
    assert "given mesh" in out and "fused mesh" in out and "(cached)" in out
    assert "proposals recall / precision" in out


def test_fused_benchmark_with_kiss_icp_poses_reports_their_error(capsys):
    assert eval_cli.run(_args(poses="kiss-icp", frames=12), encoder=HashEncoder()) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ours"]["setup"]["poses"] == "kiss-icp"
    error = doc["fusion"]["rooms"][0]["pose_error"]
    assert error["frames"] + error["skipped"] == 12
    assert 0.0 <= error["ate_m"] < 0.1 and 0.0 <= error["rotation_deg"] < 5.0
    assert doc["ours"]["proposals"]["gt"] == 4  # the estimated poses still fuse the room's objects


def test_bad_fused_options():
    with pytest.raises(InputError, match="kiss-icp"):
        eval_cli.run(_args(geometry="given", poses="kiss-icp"), encoder=HashEncoder())
    with pytest.raises(InputError, match="voxel"):
        eval_cli.run(_args(voxel=1.0), encoder=HashEncoder())
