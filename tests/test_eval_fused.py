"""`search3d-rec eval synthetic --geometry fused`: the headline path's benchmark end to end on a small room."""

from __future__ import annotations

import argparse
import json

import numpy as np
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


def test_fused_benchmark_with_estimated_poses_reports_their_error(capsys, monkeypatch):
    """The fused path fuses with the estimated poses and reports their error against the true ones (here
    a stand-in estimate: the true poses with every other camera centre 1 cm off, so ATE = 1 cm, 0°)."""
    import dataclasses

    import loaders.kiss_icp

    used = {}

    def estimate(scan):
        infos = []
        for k, info in enumerate(scan.infos):
            pose = np.array(info.cam_to_world, dtype=np.float64)
            pose[:3, 3] += [0.01 if k % 2 else -0.01, 0.0, 0.0]
            infos.append(dataclasses.replace(info, cam_to_world=pose))
        used["frames"] = len(infos)
        return scan.with_infos(infos, pose_source="kiss-icp")

    monkeypatch.setattr(loaders.kiss_icp, "estimate_poses", estimate)
    assert eval_cli.run(_args(poses="kiss-icp"), encoder=HashEncoder()) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ours"]["setup"]["poses"] == "kiss-icp" and used["frames"] == 8
    error = doc["fusion"]["rooms"][0]["pose_error"]
    assert error["frames"] == 8 and error["skipped"] == 0
    assert error["ate_m"] == pytest.approx(0.01, abs=1e-3) and error["rotation_deg"] < 1e-4
    assert doc["ours"]["proposals"]["gt"] == 4  # 1 cm off still fuses the room's objects
    assert eval_cli.run(_args(poses="kiss-icp", json=False), encoder=HashEncoder()) == 0
    assert "KISS-ICP pose error 1.0 cm / 0.00° RMSE" in capsys.readouterr().out


def test_bad_fused_options():
    with pytest.raises(InputError, match="kiss-icp"):
        eval_cli.run(_args(geometry="given", poses="kiss-icp"), encoder=HashEncoder())
    with pytest.raises(InputError, match="voxel"):
        eval_cli.run(_args(voxel=1.0), encoder=HashEncoder())


def test_both_sensors_side_by_side(capsys):
    """`--sensor both`: every room with clean and Kinect-model frames, the Kinect / clean ratios of the
    headline numbers computed from the two summaries, and the table with one column per sensor."""
    assert eval_cli.run(_args(geometry="given", sensor="both"), encoder=HashEncoder()) == 0
    doc = json.loads(capsys.readouterr().out)
    clean, kinect = doc["sensors"]["clean"]["ours"], doc["sensors"]["kinect"]["ours"]
    assert clean["setup"]["sensor"] == "clean" and kinect["setup"]["sensor"] == "kinect"
    ratio = doc["kinect_vs_clean"]["given"]["oracle_ap"]
    if clean["oracle"]["ap"] > 0:
        assert ratio == pytest.approx(kinect["oracle"]["ap"] / clean["oracle"]["ap"])
    assert eval_cli.run(_args(geometry="given", sensor="both", json=False), encoder=HashEncoder()) == 0
    out = capsys.readouterr().out
    assert "clean" in out and "kinect" in out and "kinect / clean (given mesh): part AP50" in out


def test_room_kinds_all_and_unknown():
    assert eval_cli.room_kinds(_args(kind=["all"])) == ["living_room", "bedroom", "office", "laundry", "small"]
    assert eval_cli.rooms_of(_args(kind=["small", "office"], seeds=[1, 2])) == [
        ("small", 1), ("small", 2), ("office", 1), ("office", 2)]
    with pytest.raises(InputError, match="unknown room kind"):
        eval_cli.run(_args(kind=["kitchen"]), encoder=HashEncoder())
