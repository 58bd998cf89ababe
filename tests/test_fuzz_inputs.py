"""Property-based fuzzing of MCAP bytes, scan-folder files and capture files (.sens, .r3d): whatever the damage, the CLI answers with exit
0 or 2 (never 1), at most one stderr line, no traceback, and leaves no file behind after a failure.

The default run tries a few examples per property (derandomised, so it is repeatable); set
S3D_FUZZ_EXAMPLES=200 for a long session. Every call is bounded in time by the harness.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from datetime import timedelta
from pathlib import Path

import pytest
from corpus.harness import OWN_PREFIXES, call_cli, snapshot
from corpus.inputs import FOLDER_FILES, build_base
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

EXAMPLES = int(os.environ.get("S3D_FUZZ_EXAMPLES", "6"))
RUN_EXAMPLES = max(2, EXAMPLES // 3)
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=timedelta(seconds=60),
    derandomize=True,
    database=None,
    phases=[Phase.explicit, Phase.generate],  # no shrinking: a failing example is reported as found, fast
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
RUN_FUZZ = settings(FUZZ, max_examples=RUN_EXAMPLES, deadline=timedelta(seconds=240))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return build_base(tmp_path_factory.mktemp("fuzz_base"))


# A damage: flip bytes at relative positions, then optionally cut the file or append junk.
damage = st.fixed_dictionaries(
    {
        "flips": st.lists(st.tuples(st.floats(0.0, 1.0, allow_nan=False), st.integers(0, 255)), max_size=8),
        "cut": st.one_of(st.none(), st.floats(0.0, 1.0, allow_nan=False)),
        "junk": st.binary(max_size=64),
    }
)


def _damaged(data: bytes, d: dict) -> bytes:
    out = bytearray(data)
    for where, value in d["flips"]:
        if out:
            out[min(len(out) - 1, int(where * len(out)))] = value
    if d["cut"] is not None:
        out = out[: int(d["cut"] * len(out))]
    return bytes(out) + d["junk"]


def _check(argv: list[str], folder: Path) -> None:
    before = snapshot(folder)
    code, _, err = call_cli(["--quiet", *argv], folder, seconds=180)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code in (0, 2), f"exit {code}: {err[:1500]}"
    assert "Traceback" not in err
    assert len(lines) <= 1, err[:1500]
    assert all(line.startswith(OWN_PREFIXES) for line in lines), err[:500]
    if code == 2:
        assert len(lines) == 1
    after = snapshot(folder)
    assert all(after.get(rel) == digest for rel, digest in before.items()), "an input file changed"
    new = set(after) - set(before)
    allowed = {"run.rrd", "scene.s3d"} if code == 0 else set()
    assert new <= allowed, f"left behind {sorted(new - allowed)}"


def _workdir() -> Path:
    return Path(tempfile.mkdtemp(prefix="s3d-fuzz-"))


@FUZZ
@given(d=damage)
def test_fuzzed_mcap_inspect(base, d):
    work = _workdir()
    try:
        (work / "log.mcap").write_bytes(_damaged(base["mcap"].read_bytes(), d))
        _check(["inspect", "log.mcap"], work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


@RUN_FUZZ
@given(d=damage, compressed=st.booleans())
def test_fuzzed_mcap_run(base, d, compressed):
    work = _workdir()
    try:
        src = base["mcap_jpeg" if compressed else "mcap"]
        (work / "log.mcap").write_bytes(_damaged(src.read_bytes(), d))
        _check(["run", "log.mcap", "--encoder", "demo", "--out", "run.rrd", "--scene-out", "scene.s3d"], work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


@FUZZ
@given(files=st.lists(st.sampled_from(FOLDER_FILES), min_size=1, max_size=3, unique=True), d=damage)
def test_fuzzed_scan_folder_inspect(base, files, d):
    work = _workdir()
    try:
        folder = shutil.copytree(base["folder"], work / "folder")
        for rel in files:
            (folder / rel).write_bytes(_damaged((folder / rel).read_bytes(), d))
        _check(["inspect", "folder"], work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


@RUN_FUZZ
@given(files=st.lists(st.sampled_from(FOLDER_FILES), min_size=1, max_size=3, unique=True), d=damage)
def test_fuzzed_scan_folder_run(base, files, d):
    work = _workdir()
    try:
        folder = shutil.copytree(base["folder"], work / "folder")
        for rel in files:
            (folder / rel).write_bytes(_damaged((folder / rel).read_bytes(), d))
        _check(["run", "folder", "--encoder", "demo", "--out", "run.rrd", "--scene-out", "scene.s3d"], work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


@FUZZ
@given(d=damage, which=st.sampled_from(["sens", "r3d"]))
def test_fuzzed_capture_inspect(base, d, which):
    work = _workdir()
    try:
        name = base[which].name
        (work / name).write_bytes(_damaged(base[which].read_bytes(), d))
        _check(["inspect", name], work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


@RUN_FUZZ
@given(d=damage, which=st.sampled_from(["sens", "r3d"]))
def test_fuzzed_capture_run(base, d, which):
    work = _workdir()
    try:
        name = base[which].name
        (work / name).write_bytes(_damaged(base[which].read_bytes(), d))
        _check(["run", name, "--encoder", "demo", "--out", "run.rrd", "--scene-out", "scene.s3d"], work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
