"""Object backends on a fused, Kinect-noisy room (GT carried to the fused vertices): floors on R/P."""

from __future__ import annotations

import numpy as np
import pytest

from loaders import open_scan
from search3d_rec.eval.fused import fused_room
from search3d_rec.eval.proposals import proposal_counts, proposal_summary
from search3d_rec.eval.synthetic import cached_frames
from search3d_rec.objects import propose_objects
from search3d_rec.objects.geometric import inside_hull, support_level, thin_components


@pytest.fixture(scope="module")
def fused_small():
    room = fused_room(open_scan("synthetic:small?seed=1&frames=20&sensor=kinect"))
    return cached_frames(room.scan)


def _scores(scan, props) -> dict:
    return proposal_summary([proposal_counts(scan.gt.object_instance, props.masks)])


def test_geometric_on_a_fused_kinect_room(fused_small):
    s = _scores(fused_small, propose_objects(fused_small.mesh, "geometric"))
    assert s["gt"] == 4
    assert s["recall50"] >= 0.75 and s["precision50"] >= 0.75, s


@pytest.mark.slow
def test_views_backend_on_a_fused_kinect_room(fused_small):
    props = propose_objects(fused_small.mesh, "views", scan=fused_small)
    assert props.backend == "views"
    labels = props.labels(fused_small.mesh.num_vertices)
    assert np.all(np.bincount(labels[labels >= 0]) >= 200)  # min_vertices, non-overlapping by construction
    s = _scores(fused_small, props)
    assert s["recall50"] >= 0.5 and s["precision50"] >= 0.3, s


def test_support_level_reads_a_noisy_top():
    rng = np.random.default_rng(0)
    # a table top at 0.75 m with 1 cm noise, straddling 3 cm bins, plus a little surface higher up
    height = np.concatenate([0.75 + rng.normal(0, 0.01, 4000), 1.1 + rng.normal(0, 0.002, 100)])
    area = np.full(height.size, 1e-4)
    level, band = support_level(height, area, min_area=0.15, band=0.015)
    assert abs(level - 0.75) < 0.005 and 0.015 <= band <= 0.03
    assert support_level(height, area, min_area=1.0, band=0.015) is None


def test_hull_and_thin_pieces():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    pts = np.array([[0.5, 0.5], [0.02, 0.5], [1.5, 0.5]])
    assert inside_hull(pts, square, margin=0.05).tolist() == [True, False, False]
    leg = np.column_stack([np.full(50, 0.02), np.full(50, 0.03), np.linspace(0, 0.5, 50)])
    box = np.random.default_rng(0).uniform([0, 0, 0], [0.4, 0.4, 0.5], (200, 3))
    vertices = np.concatenate([leg, box])
    masks = [np.arange(50), np.arange(50, 250)]
    assert thin_components(vertices, masks, np.array([0, 0, 1.0]), 0.1, floor=0.0) == [True, False]
    assert thin_components(vertices + [0, 0, 1.0], masks, np.array([0, 0, 1.0]), 0.1, floor=0.0) == [
        False,
        False,
    ]
