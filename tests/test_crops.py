"""Multi-level crop boxes (§3.3) on hand-computed cases."""

import numpy as np
import pytest

from search3d_rec.errors import InputError
from search3d_rec.object_features.crops import box_from_pixels, crop_boxes, cut


def test_crop_boxes_hand_case():
    # w = 50, h = 29 -> floor(5.0) = 5, floor(2.9) = 2 per level
    b = crop_boxes(100, 200, 150, 229, 640, 480)
    assert b.tolist() == [[100, 200, 150, 229], [95, 198, 155, 231], [90, 196, 160, 233]]


def test_crop_boxes_clipped_at_borders():
    # w = 40, h = 480: ex = 4·l, ey = 48·l; clipped to [0, W] × [0, H]
    b = crop_boxes(2, 0, 42, 480, 44, 480)
    assert b.tolist() == [[2, 0, 42, 480], [0, 0, 44, 480], [0, 0, 44, 480]]


def test_small_box_does_not_grow():
    # w = 9 -> floor(0.9) = 0: every level equals the tight box
    b = crop_boxes(10, 10, 19, 19, 640, 480)
    assert (b == [10, 10, 19, 19]).all()
    assert crop_boxes(10, 10, 30, 30, 640, 480, levels=1).shape == (1, 4)
    assert crop_boxes(0, 0, 100, 100, 640, 480, levels=4, ratio=0.2)[3].tolist() == [0, 0, 160, 160]


def test_bad_boxes():
    for args in [(5, 5, 5, 9, 10, 10), (0, 0, 11, 5, 10, 10), (-1, 0, 4, 4, 10, 10)]:
        with pytest.raises(InputError):
            crop_boxes(*args)
    with pytest.raises(InputError):
        crop_boxes(0, 0, 4, 4, 10, 10, levels=0)


def test_box_from_pixels_is_exclusive():
    W = 10
    pix = np.array([3 * W + 4, 5 * W + 2, 3 * W + 7])
    assert box_from_pixels(pix, W).tolist() == [2, 3, 8, 6]
    with pytest.raises(InputError):
        box_from_pixels(np.array([], int), W)


def test_cut():
    img = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
    c = cut(img, np.array([2, 1, 5, 4]))
    assert c.shape == (3, 3, 3) and c.flags["C_CONTIGUOUS"]
    assert (c == img[1:4, 2:5]).all()
    with pytest.raises(InputError):
        cut(img, np.array([0, 0, 9, 2]))
