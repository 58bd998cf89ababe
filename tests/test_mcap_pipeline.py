"""MCAP input through the method: same frames in as the folder input → same hierarchy out; the headline run."""

import json

import numpy as np
import pytest

from loaders import open_scan
from loaders.export.mcap import export_mcap
from loaders.export.scan_folder import export_scan_folder
from search3d_rec.geometry import fuse_tsdf
from search3d_rec.hierarchy import build_hierarchy
from search3d_rec.objects import propose_objects

ROOM = "synthetic:small?seed=2"


@pytest.fixture(scope="module")
def room_inputs(tmp_path_factory):
    """The same synthetic room as a lossless scan folder (no mesh) and as a raw ROS 2 MCAP log."""
    out = tmp_path_factory.mktemp("inputs")
    scan = open_scan(ROOM)
    folder = export_scan_folder(scan.with_mesh(None), out / "folder", color_format="png", include_gt=False)
    log = export_mcap(scan, out / "room.mcap", profile="ros2", compressed=False)
    return scan, folder, log


def _hierarchy(scan):
    mesh = fuse_tsdf(scan, voxel_size=0.02)
    return mesh, build_hierarchy(mesh, propose_objects(mesh, "geometric"))


def test_mcap_and_folder_give_the_same_hierarchy(room_inputs):
    _, folder, log = room_inputs
    from_folder, from_mcap = open_scan(str(folder)), open_scan(str(log))
    assert from_mcap.loader == "mcap" and len(from_mcap) == len(from_folder)
    for a, b in zip(from_folder.infos, from_mcap.infos, strict=True):
        assert np.allclose(a.cam_to_world, b.cam_to_world, atol=1e-6) and np.allclose(a.K, b.K)
    mesh_a, h_a = _hierarchy(from_folder)
    mesh_b, h_b = _hierarchy(from_mcap)
    assert h_a.num_objects >= 2 and h_a.num_segments > h_a.num_objects
    assert mesh_a.vertices.shape == mesh_b.vertices.shape
    np.testing.assert_allclose(mesh_a.vertices, mesh_b.vertices, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(h_a.object_ids, h_b.object_ids)
    np.testing.assert_array_equal(h_a.segment_ids, h_b.segment_ids)


HEADLINE_ROOM = "synthetic:living_room?seed=0&width=320&height=240&frames=60"


def test_headline_run_on_an_mcap_log_finds_wooden_things(tmp_path):
    """`search3d-rec run room.mcap --query wooden`: exit 0, a recording, and the top results are wooden.

    A furnished living room recorded as a ROS 2 log with JPEG colour and a TF tree (no mesh: TSDF fusion).
    """
    import contextlib
    import io

    from scipy.spatial import cKDTree

    from search3d_rec.cli import main
    from search3d_rec.scenefile import load_scene

    scan = open_scan(HEADLINE_ROOM)
    log = export_mcap(scan, tmp_path / "room.mcap", profile="ros2", compressed=True)
    rrd, scene_path = tmp_path / "run.rrd", tmp_path / "scene.s3d"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["--quiet", "run", str(log), "--query", "wooden", "--encoder", "demo", "--out", str(rrd),
                     "--scene-out", str(scene_path), "--json", "--top", "5"])
    assert code == 0 and rrd.exists() and scene_path.exists()
    doc = json.loads(stdout.getvalue())
    hits = doc["queries"][0]["hits"]
    assert doc["summary"]["up_source"] in ("floor", "z-up input", "cameras")
    assert hits
    # The log carries no ground truth: map the fused mesh's vertices onto the synthetic GT mesh.
    scene = load_scene(scene_path)
    gt = scan.gt
    _, nearest = cKDTree(scan.mesh.vertices).query(scene.mesh.vertices)
    material = gt.material[nearest]
    wood = gt.material_labels.index("wood")
    wooden_hits = 0
    for hit in hits[:3]:
        ids = scene.hierarchy.segment_ids if hit["kind"] == "segment" else scene.hierarchy.object_ids
        vertices = np.flatnonzero(ids == hit["id"])
        wooden_hits += np.mean(material[vertices] == wood) > 0.5
    assert wooden_hits >= 2
