"""The recording as a user sees it: the headless viewer renders the objects and merging views of a small
room, and the pictures show the hierarchy (several object colours over a real share of the view)."""

from __future__ import annotations

import os
import types

import cv2
import numpy as np
import pytest

os.environ.setdefault("RERUN_LOG_TIME", "0")

from recorders.rerun.gallery import Shot, render_gallery, rerun_executable, vulkan_available  # noqa: E402

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not vulkan_available(),
        reason="no Vulkan adapter (on a CPU machine: apt-get install mesa-vulkan-drivers libvulkan1)",
    ),
]


def _record(out) -> int:
    """A small synthetic room with its ground-truth objects and parts as the hierarchy, a few merges."""
    from loaders import open_scan
    from recorders.rerun import RerunRecorder
    from search3d_rec.hierarchy import Hierarchy

    scan = open_scan("synthetic:small?seed=1")
    gt, mesh = scan.gt, scan.mesh
    segments = gt.part_instance.astype(np.int32)
    first = np.unique(segments, return_index=True)
    seg_object = np.zeros(int(segments.max()) + 1, np.int32)
    seg_object[first[0][first[0] >= 0]] = gt.object_instance[first[1][first[0] >= 0]]
    h = Hierarchy(
        gt.object_instance.astype(np.int32), segments, seg_object, int(gt.object_instance.max()) + 1
    )
    rec = RerunRecorder(out)
    rec.on_scan(scan)
    rec.on_geometry(mesh, "given")
    rec.on_objects(mesh, h.object_ids)
    rec.on_segments(mesh, h)
    ids = segments.copy()
    merges = 0
    for obj in range(h.num_objects):
        parts = np.flatnonzero(seg_object == obj)
        for b in parts[1:]:
            a = parts[0]
            ids[ids == b] = a
            record = types.SimpleNamespace(
                object_id=obj,
                a=int(a),
                b=int(b),
                distance=0.01,
                cosine=0.9,
                size_a=1,
                size_b=1,
                centroid_a=mesh.vertices[ids == a].mean(axis=0),
                centroid_b=mesh.vertices[segments == b].mean(axis=0),
            )
            rec.on_merge(merges, record, mesh, ids)
            merges += 1
    rec.close()
    return merges


def _coloured(png_path, expected: np.ndarray | None = None) -> tuple[int, float]:
    """(distinct saturated hues covering ≥ 0.5 % of the picture each — only the hues of `expected` RGB
    colours when given —, share of saturated pixels)."""
    img = cv2.imread(str(png_path))
    assert img is not None, png_path
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    saturated = (hsv[..., 1] > 100) & (hsv[..., 2] > 60)
    hues = np.bincount(hsv[..., 0][saturated] // 12, minlength=16)  # 15 bins of 24°
    present = hues >= 0.005 * saturated.size
    if expected is not None:
        want = cv2.cvtColor(np.asarray(expected, np.uint8)[None, :, ::-1], cv2.COLOR_BGR2HSV)[0, :, 0] // 12
        present &= np.isin(np.arange(len(hues)), want)
    return int(present.sum()), float(saturated.mean())


def test_headless_viewer_shows_objects_and_merging(tmp_path):
    if rerun_executable() is None:
        pytest.skip("no rerun executable in this environment")
    rrd = tmp_path / "small.rrd"
    merges = _record(rrd)
    assert merges >= 3
    shots = [
        Shot("objects", "objects.png", view="objects"),
        Shot("segments & merging", "merging.png", sequence=merges - 1, view="merge state"),
    ]
    objects, merging = render_gallery(rrd, tmp_path / "shots", shots, max_size=640)
    from recorders.colors import palette

    hues, share = _coloured(objects, palette(4))  # the room's 4 objects
    assert hues >= 3 and share >= 0.05, (hues, share)  # objects in their palette colours, not one flat wall
    from recorders.rerun.replay import HIGHLIGHT

    hues, share = _coloured(merging, HIGHLIGHT)
    assert hues >= 1 and share >= 0.01, (hues, share)  # the merged pair stands out from the dimmed rest


def test_rerun_opens_a_scene_file_through_the_plugin(tmp_path, monkeypatch):
    """`rerun scene.s3d`: the viewer runs `rerun-loader-search3d` (the installed one, else a shim for this
    checkout) and shows the scene's objects with the run's blueprint."""
    import contextlib
    import io
    import shutil
    import stat
    import sys
    from pathlib import Path

    from search3d_rec.cli import main

    if rerun_executable() is None:
        pytest.skip("no rerun executable in this environment")
    scene = tmp_path / "scene.s3d"
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["--quiet", "run", "synthetic:small?seed=1&frames=10&width=160&height=120", "--encoder", "demo",
                     "--out", "", "--scene-out", str(scene)])
    assert code == 0
    if shutil.which("rerun-loader-search3d") is None:
        bin_dir = tmp_path / "bin"
        bin_dir.mkdir()
        shim = bin_dir / "rerun-loader-search3d"
        root = Path(__file__).resolve().parents[1]
        shim.write_text(f'#!/bin/sh\nPYTHONPATH="{root}" exec "{sys.executable}" -m search3d_rec.cli.rerun_loader "$@"\n')
        shim.chmod(shim.stat().st_mode | stat.S_IEXEC)
        monkeypatch.setenv("PATH", f"{bin_dir}:{os.environ.get('PATH', '')}")
    (objects,) = render_gallery(scene, tmp_path / "shots", [Shot("objects", "objects.png", view="objects")],
                                max_size=640, settle=6.0)
    hues, share = _coloured(objects)
    assert hues >= 2 and share >= 0.03, (hues, share)  # object colours from the scene's layers
