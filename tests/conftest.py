"""Shared fixtures. The real sample data lives in the workspace's shared/data folder next to the clone
(override with S3D_DATA=<folder holding open3d_rgbd/>)."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("RERUN_LOG_TIME", "0")


def _data_root() -> Path:
    env = os.environ.get("S3D_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def redwood_dir() -> Path:
    """The 5 real Redwood/Open3D RGB-D frames (skips when the sample data is not present)."""
    path = _data_root() / "open3d_rgbd"
    if not (path / "trajectory.log").exists():
        pytest.skip(f"sample data not found at {path} (set S3D_DATA)")
    return path


SMALL_ROOM = "synthetic:small?seed=1&frames=10"


@pytest.fixture(scope="session")
def small_scene(tmp_path_factory) -> dict[str, Path]:
    """A small procedural room built once with the demo encoder: {"scene": .s3d, "recording": .rrd}."""
    from search3d_rec.cli import main

    out = tmp_path_factory.mktemp("small_scene")
    paths = {"scene": out / "small.s3d", "recording": out / "small.rrd"}
    argv = ["--quiet", "run", SMALL_ROOM, "--encoder", "demo", "--out", str(paths["recording"]),
            "--scene-out", str(paths["scene"])]
    assert main(argv) == 0
    return paths
