"""The synthetic Kinect model: Nguyen et al.'s axial noise, holes where the sensor has none, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from loaders.synthetic import make_scene, parse_uri
from loaders.synthetic.sensor import KinectSensor, axial_sigma
from search3d_rec.errors import InputError

H, W = 480, 640
F = 0.9 * W


def plane_depth(z0: float, tilt_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact z-depth and incidence angle of a plane through (0, 0, z0), turned `tilt_deg` about the
    camera's y axis (so its depth spans many disparity steps)."""
    t = np.radians(tilt_deg)
    normal = np.array([np.sin(t), 0.0, -np.cos(t)])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - (W - 1) / 2) / F, (v - (H - 1) / 2) / F, np.ones((H, W))], -1)
    z = (normal @ np.array([0, 0, z0])) / (rays @ normal)
    cos = np.abs(rays @ normal) / np.linalg.norm(rays, axis=-1)
    return z.astype(np.float32), np.arccos(cos)


@pytest.mark.parametrize("z0", [1.0, 2.0, 3.0])
def test_axial_noise_matches_nguyen(z0):
    depth, incidence = plane_depth(z0, 10.0)
    noisy = KinectSensor().degrade_depth(depth, incidence, W / 640, np.random.default_rng(0))
    centre = np.abs(depth - z0) < 0.05 * z0  # a band around z0
    ok = centre & (noisy > 0)
    assert ok.mean() > 0.9 * centre.mean()  # a head-on plane in range keeps its depth
    measured = np.std((noisy - depth)[ok])
    expected = float(axial_sigma(z0, np.radians(10.0)))
    assert abs(measured - expected) / expected < 0.10, (z0, measured, expected)
    # quantised: values lie on the disparity grid
    fb = 580 * 0.075
    steps = fb / noisy[ok] * 8
    assert np.allclose(steps, np.round(steps), atol=1e-2)


def test_holes_where_the_sensor_has_none():
    sensor = KinectSensor()
    rng = np.random.default_rng(1)
    # a box 1.5 m away in front of a wall at 3 m: projector shadow on one side, edge drop-outs around it
    depth = np.full((H, W), 3.0, np.float32)
    depth[200:280, 300:360] = 1.5
    noisy = sensor.degrade_depth(depth, np.zeros((H, W)), 1.0, rng)
    shadow_width = 580 * 0.075 * (1 / 1.5 - 1 / 3.0)  # disparity difference in pixels (14.5)
    right = noisy[210:270, 362 : 360 + int(shadow_width) - 1]
    left = noisy[210:270, 285:298]
    assert (right == 0).mean() > 0.95  # the emitter cannot see behind the box's right side
    assert (left > 0).mean() > 0.95  # the other side is lit
    assert (noisy[205:275, 305:355] > 0).mean() > 0.99  # the box's face is measured
    # grazing angles and range limits
    flat = np.full((H, W), 2.0, np.float32)
    assert not (sensor.degrade_depth(flat, np.full((H, W), np.radians(89.0)), 1.0, rng) > 0).any()
    assert (sensor.degrade_depth(flat, np.full((H, W), np.radians(60.0)), 1.0, rng) > 0).mean() > 0.99
    far = np.full((H, W), 5.6, np.float32)
    assert not (sensor.degrade_depth(far, np.zeros((H, W)), 1.0, rng) > 0).any()
    assert not (sensor.degrade_depth(np.full((H, W), 0.3, np.float32), np.zeros((H, W)), 1.0, rng) > 0).any()


def test_rendered_room_through_the_sensor():
    uri_args = parse_uri("synthetic:small?seed=2&frames=3&sensor=kinect")
    assert uri_args["sensor"] == "kinect"
    noisy = make_scene(**uri_args)
    clean = make_scene("small", seed=2, frames=3)
    color, depth = noisy.render(1)
    color_again, depth_again = make_scene(**uri_args).render(1)
    assert np.array_equal(depth, depth_again) and np.array_equal(color, color_again)  # seeded
    clean_color, clean_depth = clean.render(1)
    hit = clean_depth > 0
    missing = hit & (depth == 0)
    assert 0.005 < missing.mean() < 0.4
    both = hit & (depth > 0)
    residual = np.abs(depth - clean_depth)[both]
    assert np.median(residual) < 3 * float(axial_sigma(np.median(clean_depth[both])))
    assert np.abs(color.astype(int) - clean_color).mean() > 1.0  # exposure, white balance, blur
    assert noisy.scan().metadata["sensor"] == "kinect" and clean.scan().metadata["sensor"] == "clean"


def test_depth_lag_moves_depth_against_colour():
    lagged = make_scene("small", seed=2, frames=4, sensor="kinect", depth_lag=1.0)
    synced = make_scene("small", seed=2, frames=4, sensor="kinect")
    assert not np.array_equal(lagged.render(1)[1], synced.render(1)[1])
    assert np.array_equal(lagged.render(1)[0], synced.render(1)[0])


@pytest.mark.parametrize(
    "uri",
    [
        "synthetic:small?sensor=lidar",
        "synthetic:small?depth_lag=0.5",
        "synthetic:small?sensor=kinect&depth_noise=0.01",
        "synthetic:small?sensor=kinect&depth_lag=9",
    ],
)
def test_bad_sensor_options(uri):
    with pytest.raises(InputError):
        make_scene(**parse_uri(uri))
