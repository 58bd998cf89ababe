"""export_mcap → open_mcap round trips on a synthetic room, file layout, determinism, atomic writes."""

import numpy as np
import pytest

from loaders import open_scan
from loaders.export.codecs import depth_to_mm
from loaders.export.mcap import export_mcap
from loaders.export.rig import OPTICAL
from loaders.mcap.describe import describe_mcap
from loaders.mcap.index import build_index
from loaders.mcap.reader import open_mcap
from search3d_rec.errors import InputError

START = 1_700_000_000 * 1_000_000_000


@pytest.fixture(scope="module")
def room():
    scan = open_scan("synthetic:small?seed=1&frames=6&width=160&height=120")
    return scan, list(scan)


def mm(depth: np.ndarray) -> np.ndarray:
    """Depth as the 16UC1 encoding stores it (whole millimetres)."""
    return depth_to_mm(depth).astype(np.float32) / np.float32(1000)


VARIANTS = {
    "ros2-raw-16UC1": dict(),
    "ros2-raw-32FC1": dict(depth_encoding="32FC1"),
    "ros2-jpeg-png": dict(compressed=True, compressed_depth="png"),
    "ros2-rvl-16UC1": dict(compressed_depth="rvl"),
    "ros2-jpeg-rvl-32FC1": dict(compressed=True, compressed_depth="rvl", depth_encoding="32FC1"),
    "ros2-png-32FC1": dict(compressed_depth="png", depth_encoding="32FC1"),
    "foxglove-raw": dict(profile="foxglove"),
    "foxglove-jpeg-png": dict(profile="foxglove", compressed=True, compressed_depth="png"),
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_round_trip(room, tmp_path, variant):
    source, frames = room
    options = VARIANTS[variant]
    path = export_mcap(source, tmp_path / f"{variant}.mcap", **options)
    scan = open_mcap(str(path))
    assert len(scan) == len(frames)
    t0 = source.infos[0].timestamp
    for src, got in zip(frames, scan, strict=True):
        assert got.timestamp == START + src.timestamp - t0
        assert np.max(np.abs(got.cam_to_world - src.cam_to_world)) < 1e-6
        np.testing.assert_allclose(got.K, src.K, atol=1e-12)
        if options.get("compressed"):
            assert np.mean(np.abs(got.color.astype(float) - src.color)) < 4.0
        else:
            assert np.array_equal(got.color, src.color)
        if options.get("depth_encoding") == "32FC1" and options.get("compressed_depth"):
            valid = src.depth > 0
            assert np.array_equal(got.depth > 0, valid)
            assert np.max(np.abs(got.depth[valid] - src.depth[valid]) / src.depth[valid]) < 6e-4
        elif options.get("depth_encoding") == "32FC1":
            assert np.array_equal(got.depth, src.depth)
        else:
            assert np.array_equal(got.depth, mm(src.depth))


def test_ros2_layout_and_tf_tree(room, tmp_path):
    source, _ = room
    path = export_mcap(source, tmp_path / "layout.mcap", compressed=True, compressed_depth="png")
    info = describe_mcap(path)
    topics = {t["topic"]: t for t in info["topics"]}
    assert set(topics) == {
        "/camera/color/image_raw/compressed",
        "/camera/aligned_depth_to_color/image_raw/compressedDepth",
        "/camera/color/camera_info",
        "/camera/aligned_depth_to_color/camera_info",
        "/tf",
        "/tf_static",
    }
    assert (
        topics["/camera/aligned_depth_to_color/image_raw/compressedDepth"]["encoding"]
        == "16UC1; compressedDepth png"
    )
    edges = {(e["parent"], e["child"]): e for e in info["tf_edges"]}
    assert set(edges) == {
        ("map", "odom"),
        ("odom", "base_link"),
        ("base_link", "camera_link"),
        ("camera_link", OPTICAL),
    }
    assert not edges["map", "odom"]["static"] and edges["base_link", "camera_link"]["static"]
    assert edges["odom", "base_link"]["samples"] == len(source)
    tf = build_index([path]).tf
    last = max(i.timestamp for i in open_mcap(str(path)).infos)
    drift = tf.lookup("map", "odom", last)
    assert 0 < np.linalg.norm(drift[:3, 3]) < 0.1  # slow map → odom drift, compensated in odom → base_link


def test_log_time_is_stamp_plus_latency(room, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    source, _ = room
    path = export_mcap(source, tmp_path / "times.mcap", latency_ns=5_000_000)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, message, msg in reader.iter_decoded_messages(topics=["/camera/color/image_raw"]):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert message.log_time - stamp == 5_000_000


def test_deterministic_and_atomic(room, tmp_path):
    source, _ = room
    a = export_mcap(source, tmp_path / "a.mcap", profile="foxglove", compressed=True)
    b = export_mcap(source, tmp_path / "b.mcap", profile="foxglove", compressed=True)
    assert a.read_bytes() == b.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "b.mcap"]  # no temporary files left

    class Broken:
        """A scan whose frames fail half-way through writing."""

        infos = source.infos

        def iter_frames(self):
            yield next(iter(source))
            raise RuntimeError("disk gone")

    with pytest.raises(RuntimeError):
        export_mcap(Broken(), tmp_path / "c.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "b.mcap"]


def test_bad_options(room, tmp_path):
    source, _ = room
    with pytest.raises(InputError, match="RVL depth exists only in the ROS 2 profile"):
        export_mcap(source, tmp_path / "x.mcap", profile="foxglove", compressed_depth="rvl")
    with pytest.raises(InputError, match="profile must be"):
        export_mcap(source, tmp_path / "x.mcap", profile="ros1")
    assert not (tmp_path / "x.mcap").exists()
