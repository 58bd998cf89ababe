"""export_scan_folder → open_scan round trips (hand-made scan and the synthetic room)."""

import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from loaders import loaders, open_scan
from loaders.export.scan_folder import export_scan_folder
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, GroundTruth, Mesh, Scan

W, H = 40, 30
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "export_scan_folder.py"


def _pose(i: int) -> np.ndarray:
    c, s = np.cos(0.3 * i), np.sin(0.3 * i)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [0.123456789 * i, -1.0 / 3.0, 1.5]
    return T


def _pixels(i: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(i)
    y, x = np.mgrid[0:H, 0:W]
    color = np.stack([x * 6, y * 8, np.full_like(x, 30 * i)], -1).astype(np.uint8)
    depth = (1.0 + 0.01 * x + rng.uniform(0, 0.5, (H, W))).astype(np.float32)
    depth[0, :5] = 0.0
    return color, depth


def hand_made_scan(n: int = 4, unposed: tuple[int, ...] = ()) -> Scan:
    K = np.array([[50.5, 0, 19.75], [0, 49.25, 14.5], [0, 0, 1]])
    infos = [FrameInfo(i, 1_000_000_000 + 33_333_333 * i, K, None if i in unposed else _pose(i), W, H, name=f"f{i}")
             for i in range(n)]
    vertices = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    faces = np.arange(48).reshape(16, 3)
    colors = np.random.default_rng(1).integers(0, 256, (50, 3)).astype(np.uint8)
    gt = GroundTruth(
        object_instance=np.repeat(np.arange(5), 10) - 1,
        part_instance=np.arange(50) // 5,
        object_class=np.repeat([0, 1, 1, 2, 2], 10),
        part_class=np.arange(50) % 3,
        material=np.arange(50) % 2,
        color_name=np.full(50, -1),
        object_labels=["floor", "chair", "table"],
        part_labels=["seat", "leg", "backrest"],
        material_labels=["wood", "metal"],
        color_labels=[],
    )
    return Scan("hand made: 1", "test", infos, lambda info: _pixels(info.index), mesh=Mesh(vertices, faces, colors),
                gt=gt, metadata={"kind": "test", "not_json": object()}, loader="test")


def _assert_same_frames(a: Scan, b: Scan, color_atol: float = 0.0) -> None:
    assert [i.index for i in a.infos] == [i.index for i in b.infos]
    assert [i.timestamp for i in a.infos] == [i.timestamp for i in b.infos]
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa.K, fb.K)
        np.testing.assert_array_equal(fa.cam_to_world, fb.cam_to_world)
        assert np.abs(fa.depth - fb.depth).max() <= 0.001
        assert ((fa.depth == 0) == (fb.depth == 0)).all()
        diff = np.abs(fa.color.astype(int) - fb.color.astype(int))
        assert diff.max() == 0 if color_atol == 0 else diff.mean() <= color_atol


def _assert_same_mesh_and_gt(a: Scan, b: Scan) -> None:
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    np.testing.assert_array_equal(a.mesh.colors, b.mesh.colors)
    for key in ("object_instance", "part_instance", "object_class", "part_class", "material", "color_name"):
        np.testing.assert_array_equal(getattr(a.gt, key), getattr(b.gt, key))
    for key in ("object_labels", "part_labels", "material_labels", "color_labels"):
        assert getattr(a.gt, key) == getattr(b.gt, key)


def test_png_round_trip_is_exact(tmp_path):
    scan = hand_made_scan()
    out = export_scan_folder(scan, tmp_path / "out", color_format="png")
    back = open_scan(str(out))
    assert back.loader == "scannet" and back.name == scan.name
    _assert_same_frames(scan, back)
    _assert_same_mesh_and_gt(scan, back)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temp folder left


def test_jpeg_round_trip_and_unposed_frames(tmp_path):
    scan = hand_made_scan(5, unposed=(2,))
    out = export_scan_folder(scan, tmp_path / "out", jpeg_quality=95, include_gt=False)
    assert np.isinf(np.loadtxt(out / "pose" / "2.txt")).all()  # ScanNet's marker for "no pose"
    back = open_scan(str(out))
    assert [i.index for i in back.infos] == [0, 1, 3, 4] and len(back.skipped_frames) == 1
    _assert_same_frames(scan.with_infos([i for i in scan.infos if i.index != 2]), back, color_atol=3.0)
    assert back.gt is None and back.mesh.num_vertices == 50


def test_export_is_atomic_and_refuses_to_clobber(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="not empty"):
        export_scan_folder(hand_made_scan(2), out)
    assert (out / "keep.txt").exists()

    broken = hand_made_scan(3)
    broken._read_pixels = lambda info: (_ for _ in ()).throw(RuntimeError("disk gone")) if info.index == 2 else _pixels(0)
    with pytest.raises(RuntimeError):
        export_scan_folder(broken, tmp_path / "other")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]

    export_scan_folder(hand_made_scan(2), out, overwrite=True)
    assert not (out / "keep.txt").exists() and len(open_scan(str(out))) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.skipif("synthetic" not in {s.name for s in loaders()}, reason="synthetic loader not available")
def test_synthetic_round_trip(tmp_path):
    scan = open_scan("synthetic:small?seed=1&frames=3&width=96&height=72")
    assert scan.mesh is not None and scan.gt is not None
    back = open_scan(str(export_scan_folder(scan, tmp_path / "room", color_format="png")))
    _assert_same_frames(scan, back)
    _assert_same_mesh_and_gt(scan, back)


@pytest.mark.skipif("synthetic" not in {s.name for s in loaders()}, reason="synthetic loader not available")
def test_example_script(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["export_scan_folder.py", "synthetic:small?frames=2&width=48&height=36",
                                      str(tmp_path / "ex"), "--png"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(EXAMPLE), run_name="__main__")
    assert done.value.code == 0
    assert "wrote 2 frames" in capsys.readouterr().out
    assert len(open_scan(str(tmp_path / "ex"))) == 2


def test_depth_to_mm_has_one_rule():
    from loaders.export.codecs import depth_mm_and_dropped, depth_to_mm

    depth = np.array([1.2344, 1.2346, 0.0004, 0.0, -1.0, np.nan, np.inf, -np.inf, 65.535, 65.5356], np.float32)
    np.testing.assert_array_equal(depth_to_mm(depth), [1234, 1235, 0, 0, 0, 0, 0, 0, 65535, 0])
    assert depth_to_mm(depth).dtype == np.uint16
    ranged, dropped = depth_mm_and_dropped(np.array([[2.0, 2.0006], [np.inf, 0.5]]), max_m=2.0)
    np.testing.assert_array_equal(ranged, [[2000, 0], [0, 500]])
    assert dropped == 1  # the real depth beyond the range; inf is invalid, not far
    assert depth_mm_and_dropped(depth)[1] == 1


def test_scan_folder_depth_follows_the_rule(tmp_path, caplog):
    import cv2

    from loaders.export.codecs import depth_to_mm

    scan = hand_made_scan(1)
    color, depth = _pixels(0)
    depth[1, :3] = (70.0, np.nan, -0.5)
    scan._read_pixels = lambda info: (color, depth)
    with caplog.at_level("WARNING", logger="search3d_rec"):
        out = export_scan_folder(scan, tmp_path / "out")
    written = cv2.imread(str(out / "depth" / "0.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(written, depth_to_mm(depth))
    assert written[1, :3].tolist() == [0, 0, 0]
    assert any("1 depth pixel(s) beyond 65.535 m" in r.message for r in caplog.records)


def test_atomic_dir_replaces_only_when_complete(tmp_path):
    from search3d_rec.atomic import atomic_dir

    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("first")
        assert not out.exists()
    assert (out / "a.txt").read_text() == "first"
    with pytest.raises(RuntimeError), atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("second")
        raise RuntimeError("failed half-way")
    assert (out / "a.txt").read_text() == "first" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    with atomic_dir(out) as tmp:
        (tmp / "b.txt").write_text("third")
    assert sorted(p.name for p in out.iterdir()) == ["b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
