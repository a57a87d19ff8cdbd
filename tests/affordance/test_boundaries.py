"""Object-boundary labels (:mod:`multicup.affordance.boundaries`): known segmentations, shapes, errors."""

from __future__ import annotations

import numpy as np
import pytest

from multicup.affordance.boundaries import BOUNDARY_BAND_PX, boundary_discontinuities, boundary_labels
from multicup.errors import InputError


def _cols(labels: np.ndarray) -> list[int]:
    """The labelled columns of a segmentation whose rows are all alike."""
    return np.flatnonzero(labels[0]).tolist()


def test_two_flush_boxes_side_by_side():
    """Box 1 in columns 4-11, box 2 in 12-19, bin around: bands of 2 px on each side of every edge."""
    seg = np.zeros((6, 24), np.int32)
    seg[:, 4:12] = 1
    seg[:, 12:20] = 2
    b = boundary_labels(seg)
    assert b.dtype == np.float32 and b.shape == seg.shape
    assert set(np.unique(b)) == {0.0, 1.0}
    # bin|1 between 3 and 4, 1|2 between 11 and 12, 2|bin between 19 and 20: 2 px each side
    assert _cols(b) == [2, 3, 4, 5, 10, 11, 12, 13, 18, 19, 20, 21]
    assert (b == b[0]).all()  # every row alike (the image border is no boundary)


def test_band_width_is_the_distance_to_the_discontinuity():
    seg = np.zeros((3, 12), np.int32)
    seg[:, 6:] = 3
    assert _cols(boundary_labels(seg, band_px=0.5)) == [5, 6]  # the pixels at 0.5 px
    assert _cols(boundary_labels(seg, band_px=1.0)) == [5, 6]
    assert _cols(boundary_labels(seg, band_px=1.5)) == [4, 5, 6, 7]
    assert _cols(boundary_labels(seg, band_px=2.49)) == [4, 5, 6, 7]
    assert _cols(boundary_labels(seg, band_px=2.5)) == [3, 4, 5, 6, 7, 8]
    assert BOUNDARY_BAND_PX == 2.0


def test_box_on_the_bin_floor():
    """A 6 x 6 box (rows and columns 7-12) on the bin floor: a ring 2 px inside and outside its edge."""
    seg = np.zeros((20, 20), np.int32)
    seg[7:13, 7:13] = 5
    b = boundary_labels(seg).astype(bool)
    expect = np.zeros((20, 20), bool)
    expect[5:15, 5:15] = True  # 2 px outside
    expect[9:11, 9:11] = False  # more than 2 px inside: the 2 x 2 centre (2.5 px from every edge)
    # the corners of the outer square: (5, 5) is 2.5 px from the nearest discontinuities, (6.5, 7) and (7, 6.5)
    for r, c in [(5, 5), (5, 14), (14, 5), (14, 14)]:
        expect[r, c] = False
    np.testing.assert_array_equal(b, expect)
    # known distances: (6, 6) is 1.12 px from (6.5, 7), (5, 6) 1.80 px: marked; (5, 5) 2.5 px: not
    assert b[6, 6] and b[5, 6] and not b[5, 5]


def test_bin_background_edge_gives_nothing():
    seg = np.full((10, 16), -1, np.int32)
    seg[2:8, 3:13] = 0  # the bin, surrounded by background
    assert not boundary_labels(seg).any()
    h, v = boundary_discontinuities(seg)
    assert h.shape == (10, 15) and v.shape == (9, 16) and not h.any() and not v.any()
    seg[4, 6] = 1  # one object pixel on the bin: a disc of radius 2 px around its 4 edges
    b = boundary_labels(seg).astype(bool)
    assert b[4, 6] and b[4, 4] and b[4, 8] and b[2, 6] and b[6, 6] and b[3, 5]
    assert not b[4, 3] and not b[4, 9] and not b[2, 4] and b.sum() == 21


def test_object_against_background_counts():
    seg = np.full((4, 10), -1, np.int32)
    seg[:, 5:] = 2
    assert _cols(boundary_labels(seg)) == [3, 4, 5, 6]


def test_mirror_and_transpose_commute_with_the_labels():
    rng = np.random.default_rng(0)
    seg = rng.integers(-1, 4, (15, 21)).astype(np.int32)
    seg = np.repeat(np.repeat(seg, 3, 0), 3, 1)  # blocky regions
    b = boundary_labels(seg)
    np.testing.assert_array_equal(boundary_labels(seg[:, ::-1]), b[:, ::-1])
    np.testing.assert_array_equal(boundary_labels(seg[::-1]), b[::-1])
    np.testing.assert_array_equal(boundary_labels(np.ascontiguousarray(seg.T)), b.T)


def test_bad_input_raises_input_error():
    with pytest.raises(InputError, match="segmentation"):
        boundary_labels(np.zeros((4, 4), np.float32))
    with pytest.raises(InputError, match="segmentation"):
        boundary_labels(np.zeros((2, 4, 4), np.int32))
    with pytest.raises(InputError, match="band_px"):
        boundary_labels(np.zeros((4, 4), np.int32), band_px=0.0)
    assert not boundary_labels(np.zeros((1, 1), np.int32)).any()
