"""The depth the 2D segmenter sees: the scene mesh rendered at each pose, sensor holes filled."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.scan import Frame
from search3d_rec.segment_features.segment_depth import SegmentDepth, fill_holes
from search3d_rec.segment_features.segments2d import GraphSegmenter, region_purity


@pytest.fixture(scope="module")
def rooms():
    """The same small room rendered exactly and through the Kinect model."""
    from loaders.synthetic.scene import make_scene

    return make_scene("small", 3), make_scene("small", 3, sensor="kinect")


@pytest.fixture(scope="module")
def living_rooms():
    """A living room at the sensor's 640×480, exact and through the Kinect model."""
    from loaders.synthetic.scene import make_scene

    return make_scene("living_room", 3, frames=30), make_scene("living_room", 3, frames=30, sensor="kinect")


def _frame(scene, i: int) -> Frame:
    color, depth = scene.render(i)
    return Frame(i, 0, color, depth, scene.K, scene.poses[i])


def test_rendered_depth_is_the_renderers_z_depth_at_integer_pixel_centres(rooms):
    clean, _ = rooms
    frame = _frame(clean, 4)
    rendered = SegmentDepth(clean.mesh, stride=1).render(frame.K, frame.cam_to_world, frame.width, frame.height)
    both = (rendered > 0) & (frame.depth > 0)
    assert both.mean() > 0.95
    assert np.abs(rendered[both] - frame.depth[both]).max() < 1e-4  # metres


def test_strided_rendering_repeats_each_ray_over_its_block(rooms):
    clean, _ = rooms
    frame = _frame(clean, 4)
    depth = SegmentDepth(clean.mesh, stride=2)
    full = SegmentDepth(clean.mesh, stride=1).render(frame.K, frame.cam_to_world, frame.width, frame.height)
    half = depth.render(frame.K, frame.cam_to_world, frame.width, frame.height)
    assert half.shape == full.shape
    assert np.array_equal(half[::2, ::2], full[::2, ::2]) and np.array_equal(half[1::2, 1::2], full[::2, ::2])


def test_fill_holes_fills_from_the_nearest_side_and_leaves_large_holes():
    depth = np.full((40, 40), 2.0, np.float32)
    depth[:, :20] = 1.0  # a near surface on the left
    depth[10:30, 19:23] = 0.0  # a 4 px hole at the step (a projector shadow)
    depth[0:2, 0:40] = 0.0  # two empty rows: filled from below
    big = depth.copy()
    big[5:40, 25:40] = 0.0  # a 15 px wide hole reaching the border
    out = fill_holes(depth, max_px=8)
    assert (out > 0).all()
    # each hole pixel takes its nearest side; the farther one where both are equally near
    assert (out[12:28, 19:21] == 1.0).all() and (out[12:28, 21:23] == 2.0).all()
    out_big = fill_holes(big, max_px=4)
    assert (out_big[20:40, 32:40] == 0).all()  # beyond max_px: left empty


def test_pixels_the_mesh_misses_take_the_hole_filled_sensor_depth(rooms):
    clean, _ = rooms
    frame = _frame(clean, 4)
    depth = SegmentDepth(clean.mesh)
    far = dataclasses.replace(frame, cam_to_world=frame.cam_to_world.copy())
    far.cam_to_world[:3, 3] += 100.0  # the camera far outside the room: the mesh is nowhere in view
    assert not depth.render(far.K, far.cam_to_world, far.width, far.height).any()
    assert np.array_equal(depth(far), fill_holes(frame.depth))
    assert np.allclose(depth(frame), depth.render(frame.K, frame.cam_to_world, frame.width, frame.height))


def test_sensor_source_and_bad_settings():
    frame = Frame(0, 0, np.zeros((8, 8, 3), np.uint8), np.ones((8, 8), np.float32), np.eye(3), np.eye(4))
    assert np.array_equal(SegmentDepth(None, source="sensor")(frame), frame.depth)
    with pytest.raises(InputError, match="depth source"):
        SegmentDepth(None, source="lidar")
    with pytest.raises(InputError, match="stride"):
        SegmentDepth(None, stride=0)


def test_on_kinect_frames_mesh_depth_gives_purer_regions_than_sensor_depth(living_rooms):
    """The cause of weak part features on realistic depth, and its fix, on one room's frames: the default
    segmenter's regions on Kinect-model frames stay within one GT part far better with the mesh's depth."""
    clean, kinect = living_rooms
    segmenter = GraphSegmenter()
    depth = SegmentDepth(kinect.mesh)
    purity = {"sensor": [], "mesh": [], "clean": []}
    for i in (3, 15, 27):
        frame = _frame(kinect, i)
        parts = clean.render_labels(i)["part_instance"]
        purity["sensor"].append(region_purity(segmenter(frame.color, frame.depth, frame.K), parts)[1])
        purity["mesh"].append(region_purity(segmenter(frame.color, depth(frame), frame.K), parts)[1])
        c = _frame(clean, i)
        purity["clean"].append(region_purity(segmenter(c.color, c.depth, c.K), parts)[1])
    sensor, mesh, exact = (float(np.mean(v)) for v in purity.values())
    assert mesh > sensor + 0.05, purity
    assert mesh > exact - 0.03, purity  # about as pure as on exact frames
