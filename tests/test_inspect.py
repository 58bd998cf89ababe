"""describe_scan / format_description on the real Redwood frames and a scan with mesh + ground truth."""

import json

import numpy as np

from loaders import open_scan
from search3d_rec.inspect import describe_scan, format_description
from search3d_rec.scan import FrameInfo, GroundTruth, Mesh, Scan


def test_describe_redwood(redwood_dir):
    scan = open_scan(str(redwood_dir))
    d = describe_scan(scan)
    assert d["loader"] == "redwood" and d["frames"] == 5 and d["posed_frames"] == 5
    assert d["resolution"] == [640, 480]
    assert d["intrinsics"]["K"][0] == [525.0, 0.0, 319.5] and d["intrinsics"]["varies"] is False
    assert d["time"]["first_ns"] == 0 and abs(d["time"]["rate_hz"] - 30.0) < 1e-3
    assert d["mesh"] is None and d["ground_truth"] is None and d["skipped_frames"] == 0
    assert d["pose_source"] == "redwood trajectory.log"
    text = format_description(d)
    assert "5 at 640x480, 5 posed" in text and "fx=525.00" in text and "mesh        none" in text


def test_per_frame_is_json(redwood_dir):
    d = describe_scan(open_scan(str(redwood_dir)), per_frame=True)
    back = json.loads(json.dumps(d))
    assert back == d
    frames = back["per_frame"]
    assert [f["index"] for f in frames] == [0, 1, 2, 3, 4]
    assert np.allclose(np.linalg.det(np.array(frames[4]["cam_to_world"])[:3, :3]), 1.0)


def test_describe_mesh_gt_and_missing_poses():
    K = np.eye(3)
    infos = [FrameInfo(0, 0, K, None, 4, 3), FrameInfo(1, 500_000_000, K * 2, np.eye(4), 4, 3)]
    n = 6
    gt = GroundTruth(np.array([-1, -1, 0, 0, 1, 1]), np.array([-1, -1, 0, 1, 2, 2]), np.array([0, 0, 1, 1, 1, 1]),
                     np.array([-1, -1, 0, 1, 0, 0]), np.zeros(n, int), np.full(n, -1), ["floor", "chair"],
                     ["seat", "leg"], ["wood"], [])
    mesh = Mesh(np.zeros((n, 3)), np.array([[0, 1, 2], [3, 4, 5]]))
    scan = Scan("t", "test", infos, lambda i: None, mesh=mesh, gt=gt, metadata={"a": np.arange(2)})
    d = describe_scan(scan, per_frame=True)
    json.dumps(d)
    assert d["posed_frames"] == 1 and d["per_frame"][0]["cam_to_world"] is None
    assert d["intrinsics"]["varies"] is True and d["time"]["duration_s"] == 0.5
    assert d["mesh"] == {"vertices": 6, "faces": 2, "colors": False}
    assert d["ground_truth"]["objects"] == 2 and d["ground_truth"]["parts"] == 3
    assert d["ground_truth"]["object_classes"] == {"floor": 2, "chair": 4}
    assert d["metadata"] == {"a": [0, 1]}
    assert "2 objects, 3 parts" in format_description(d)
