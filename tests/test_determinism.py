"""Same input, same output: the steps whose libraries are not deterministic by themselves."""

import numpy as np

from loaders import open_scan
from search3d_rec.geometry import fuse_tsdf


def test_tsdf_fusion_numbers_vertices_the_same_way_every_run():
    scan = open_scan("synthetic:small?seed=2&frames=12").with_mesh(None)
    a, b = fuse_tsdf(scan), fuse_tsdf(scan)
    assert a.num_vertices > 1000
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.colors, b.colors)
    assert np.all(np.diff(a.vertices[:, 0]) >= 0)  # sorted by x first
