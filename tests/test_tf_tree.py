"""TF buffer: composition, interpolation, refusal to extrapolate, static edges, frame-id clean-up."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loaders.tf_tree import TfBuffer, TfConnectError, TfExtrapolationError, make_transform, slerp

S = 1_000_000_000


def rot_z(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_quat()


@pytest.fixture
def tree() -> TfBuffer:
    """map → odom (dynamic, 0..2 s) → base_link (static) → camera (static)."""
    tf = TfBuffer()
    tf.add("map", "odom", 0, [0, 0, 0], rot_z(0))
    tf.add("map", "odom", 1 * S, [1, 0, 0], rot_z(90))
    tf.add("map", "odom", 2 * S, [1, 2, 0], rot_z(90))
    tf.add("odom", "base_link", 5, [0.5, 0, 0], rot_z(0), static=True)
    tf.add("base_link", "camera", 5, [0, 0, 1], rot_z(-90), static=True)
    return tf


def test_exact_samples_compose_the_chain(tree):
    T = tree.lookup("map", "camera", 1 * S)
    expected = (
        make_transform([1, 0, 0], rot_z(90))
        @ make_transform([0.5, 0, 0], rot_z(0))
        @ make_transform([0, 0, 1], rot_z(-90))
    )
    np.testing.assert_allclose(T, expected, atol=1e-12)
    # the inverse direction and a lookup between siblings' descendants
    np.testing.assert_allclose(tree.lookup("camera", "map", 1 * S), np.linalg.inv(expected), atol=1e-12)
    np.testing.assert_allclose(
        tree.lookup("base_link", "camera", 7 * S), make_transform([0, 0, 1], rot_z(-90))
    )


def test_interpolation_lerps_translation_and_slerps_rotation(tree):
    T = tree.lookup("map", "odom", S // 2)
    np.testing.assert_allclose(T[:3, 3], [0.5, 0, 0], atol=1e-12)
    angle = Rotation.from_matrix(T[:3, :3]).as_euler("zyx", degrees=True)[0]
    assert angle == pytest.approx(45.0, abs=1e-9)
    T = tree.lookup("map", "odom", 1 * S + S // 4)
    np.testing.assert_allclose(T[:3, 3], [1, 0.5, 0], atol=1e-12)


def test_slerp_takes_the_short_arc():
    q0, q1 = rot_z(10), -rot_z(30)  # the same rotation as rot_z(30), opposite sign
    q = slerp(q0, q1, 0.5)
    assert Rotation.from_quat(q).as_euler("zyx", degrees=True)[0] == pytest.approx(20.0)


def test_never_extrapolates(tree):
    with pytest.raises(TfExtrapolationError):
        tree.lookup("map", "camera", 2 * S + 1)
    with pytest.raises(TfExtrapolationError):
        tree.lookup("map", "camera", -1)
    assert tree.time_range("camera") == (0, 2 * S)


def test_static_edges_hold_at_all_times_and_are_not_overridden(tree):
    far = 10_000 * S
    np.testing.assert_allclose(tree.lookup("odom", "base_link", far)[:3, 3], [0.5, 0, 0])
    tree.add("odom", "base_link", far, [9, 9, 9], rot_z(0))  # a dynamic sample does not replace a static edge
    np.testing.assert_allclose(tree.lookup("odom", "base_link", 0)[:3, 3], [0.5, 0, 0])
    assert tree.time_range("base_link", target="odom") is None  # static below odom
    assert tree.time_range("base_link") == (0, 2 * S)  # but map → odom is dynamic
    assert tree.is_dynamic_path("camera")


def test_leading_slash_is_ignored():
    tf = TfBuffer()
    tf.add("/map", "/base_link", 0, [1, 2, 3], rot_z(0), static=True)
    np.testing.assert_allclose(tf.lookup("map", "/base_link", 0)[:3, 3], [1, 2, 3])
    assert tf.frames() == ["base_link", "map"]
    assert tf.root_of("/base_link") == "map"


def test_disconnected_frames_name_the_known_frames(tree):
    tree.add("world", "other", 0, [0, 0, 0], rot_z(0), static=True)
    with pytest.raises(TfConnectError, match="known frames: base_link, camera, map, odom, other, world"):
        tree.lookup("map", "other", S)


def test_long_gap_is_refused_but_normal_spacing_interpolates():
    tf = TfBuffer()
    for k in list(range(10)) + list(range(40, 50)):  # 10 Hz with a 3 s hole
        tf.add("map", "base", k * S // 10, [k, 0, 0], rot_z(0))
    np.testing.assert_allclose(tf.lookup("map", "base", S // 20)[:3, 3], [0.5, 0, 0])
    with pytest.raises(TfExtrapolationError, match="gap"):
        tf.lookup("map", "base", 2 * S)


def test_unsorted_and_repeated_samples():
    tf = TfBuffer()
    tf.add("map", "base", 2 * S, [2, 0, 0], rot_z(0))
    tf.add("map", "base", 0, [0, 0, 0], rot_z(0))
    tf.add("map", "base", 2 * S, [4, 0, 0], rot_z(0))  # same stamp again: the later sample wins
    np.testing.assert_allclose(tf.lookup("map", "base", S)[:3, 3], [2, 0, 0])
