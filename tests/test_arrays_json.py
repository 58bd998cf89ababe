"""The shared row normalisation and JSON helpers."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from search3d_rec.arrays import normalize_rows
from search3d_rec.jsonable import to_jsonable


def test_normalize_rows_unit_and_zero_rows():
    x = np.array([[3.0, 4.0], [0.0, 0.0], [1e-13, 0.0]], np.float16).astype(np.float32)
    out = normalize_rows(x)
    assert out.dtype == np.float32 and out.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(out[0], [0.6, 0.8], rtol=1e-6)
    assert not out[1:].any()


def test_normalize_rows_float16_and_float32_inputs_agree():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 16)).astype(np.float16)
    np.testing.assert_allclose(normalize_rows(x), normalize_rows(x.astype(np.float32)), atol=1e-7)
    assert normalize_rows(x, dtype=np.float64).dtype == np.float64


def test_to_jsonable_nested_numpy_nan_and_paths():
    value = {1: np.float32(0.5), "a": np.arange(3), "n": [math.nan, np.float64(np.inf)], "p": Path("x/y")}
    out = to_jsonable(value)
    assert out == {"1": 0.5, "a": [0, 1, 2], "n": [None, None], "p": "x/y"}
    json.dumps(out, allow_nan=False)


def test_to_jsonable_strict_refuses_unknown_objects():
    with pytest.raises(TypeError, match="object is not JSON"):
        to_jsonable({"x": object()})
    assert to_jsonable({"x": object()}, strict=False)["x"].startswith("<object")


def test_atomic_output_permissions_and_atomic_dir(tmp_path):
    """A shared output gets the asked permissions; a folder appears whole or not at all."""
    import os

    import pytest

    from search3d_rec.atomic import atomic_dir, atomic_output

    target = tmp_path / "scene.bin"
    with atomic_output(target, permissions=0o640) as f:
        f.write(b"x")
    assert target.read_bytes() == b"x" and (os.stat(target).st_mode & 0o777) == 0o640

    folder = tmp_path / "ws"
    with atomic_dir(folder) as tmp:
        (tmp / "a.txt").write_text("1")
        assert not folder.exists()
    assert (folder / "a.txt").read_text() == "1"
    with pytest.raises(RuntimeError), atomic_dir(folder) as tmp:
        (tmp / "b.txt").write_text("2")
        raise RuntimeError("writer failed")
    assert sorted(p.name for p in folder.iterdir()) == ["a.txt"]  # the old folder is untouched
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary left
