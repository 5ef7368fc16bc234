"""IR_Region.m's growth by intensity distance, on small frames whose region is worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing.intensity_region import (
    THESIS_MAX_DISTANCE,
    grow_by_intensity,
    ir_region_thesis,
    random_seed_in_band,
)
from preprocessing.thermal import in_band, region_grow


def test_growth_follows_the_running_mean_along_a_ramp():
    # Seed 0, then 10 (|10 - 0| < 30, mean 5), 20 (15, mean 10), 30 (20, mean 15),
    # 40 (25, mean 20); 50 is 30 from the mean, not < 30: the region stops there.
    ramp = np.array([[0, 10, 20, 30, 40, 50, 60, 70]], np.uint8)
    region = grow_by_intensity(ramp, (0, 0), 30)
    assert region.astype(int).tolist() == [[1, 1, 1, 1, 1, 0, 0, 0]]
    # The kit's connected-component growth over a band takes the whole connected band instead.
    band = in_band(ramp, (0, 70))
    assert region_grow(band, np.eye(1, 8, dtype=bool)).all()


def test_growth_fills_a_block_and_stops_at_its_edge():
    frame = np.full((8, 8), 10, np.uint8)
    frame[2:5, 3:7] = 100
    frame[3, 4] = 115  # inside the 30-level distance of the block's mean
    region = grow_by_intensity(frame, (2, 3), THESIS_MAX_DISTANCE)
    expected = np.zeros((8, 8), bool)
    expected[2:5, 3:7] = True
    np.testing.assert_array_equal(region, expected)


def test_growth_is_4_connected():
    frame = np.array([[50, 0], [0, 50]], np.uint8)
    assert grow_by_intensity(frame, (0, 0), 10).astype(int).tolist() == [[1, 0], [0, 0]]


def test_float_frames_are_rounded_to_grey_levels():
    frame = np.array([[10.2, 39.6, 40.4]], np.float32)  # levels 10, 40, 40
    assert grow_by_intensity(frame, (0, 0), 30.5).astype(int).tolist() == [[1, 1, 1]]
    assert grow_by_intensity(frame, (0, 0), 30).astype(int).tolist() == [[1, 0, 0]]


def test_seed_lies_strictly_inside_the_band_and_is_repeatable():
    frame = np.array([[10, 20, 30, 40]], np.uint8)
    for seed in range(20):
        assert random_seed_in_band(frame, (10, 30), seed) == (0, 1)
    assert random_seed_in_band(frame, (5, 45), 3) == random_seed_in_band(frame, (5, 45), 3)
    with pytest.raises(ValueError, match="no pixel lies strictly inside"):
        random_seed_in_band(frame, (40, 50))


def test_ir_region_thesis_grows_the_block_the_seed_falls_in():
    frame = np.full((10, 10), 200, np.uint8)
    frame[1:6, 1:6] = 90
    region = ir_region_thesis(frame, (60, 120), rng=1)
    np.testing.assert_array_equal(region, frame == 90)


def test_bad_arguments_are_refused():
    frame = np.zeros((3, 3), np.uint8)
    with pytest.raises(ValueError, match="outside the 3 x 3 frame"):
        grow_by_intensity(frame, (3, 0))
    with pytest.raises(ValueError, match="max_distance must be > 0"):
        grow_by_intensity(frame, (0, 0), 0)
    with pytest.raises(ValueError, match=r"\(H, W\) frame"):
        grow_by_intensity(np.zeros((3, 3, 3), np.uint8), (0, 0))
