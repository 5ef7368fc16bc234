"""vegdetect_IRR.m's composition: colour selection, MNDVI > 0.9, (colour | index) & genetic region."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing.thermal import threshold_otsu, threshold_triangle
from preprocessing.trf_thesis import (
    THESIS_INDEX_THRESHOLD,
    colour_selection,
    index_mask_thesis,
    thesis_band,
    trf_thesis_details,
)


def _scene(time_of_day="day"):
    visual = np.full((40, 60, 3), (150, 150, 150), np.uint8)  # grey pavement
    visual[:5] = (150, 190, 240)  # sky
    visual[10:30, 5:25] = (40, 120, 30)  # leaves: green
    visual[10:30, 35:55] = (120, 80, 40)  # brown paint, the colour selection's false detect
    thermal = np.full((40, 60), 170 if time_of_day == "day" else 60, np.uint8)
    thermal[:5] = 20
    thermal[10:30, 5:25] = 90 if time_of_day == "day" else 110
    thermal[10:30, 35:55] = 175 if time_of_day == "day" else 65  # as warm as the pavement
    truth = np.zeros((40, 60), bool)
    truth[10:30, 5:25] = True
    return visual, thermal, truth


def test_colour_selection_hand_worked():
    frame = np.array(
        [[[40, 120, 30], [120, 80, 40], [200, 200, 200], [120, 100, 40], [230, 150, 60]]], np.uint8
    )
    green, brown = colour_selection(frame)
    assert green.astype(int).tolist() == [[1, 0, 0, 0, 0]]
    # [120, 80, 40]: hue 60 * 40 / 80 = 30 deg, saturation 80 / 120, value 120: brown.
    # [120, 100, 40]: hue 60 * 60 / 80 = 45 deg: brown (the edge is in). [230, ...]: too bright.
    assert brown.astype(int).tolist() == [[0, 1, 0, 1, 0]]


def test_index_mask_is_a_fixed_threshold_of_0_9():
    assert THESIS_INDEX_THRESHOLD == 0.9
    visual = np.zeros((1, 2, 3), np.uint8)
    visual[0, :, 0] = (10, 12)  # red
    ir = np.array([[200, 200]], np.uint8)
    # (200 - 10) / 210 = 0.905 > 0.9; (200 - 12) / 212 = 0.887 < 0.9.
    assert index_mask_thesis(visual, ir).tolist() == [[True, False]]
    assert index_mask_thesis(visual, ir, threshold=0.8).tolist() == [[True, True]]


def test_thesis_band_lies_between_the_triangle_and_otsu_thresholds():
    _, thermal, _ = _scene()
    low, high = thesis_band(thermal)
    assert {low, high} == {threshold_triangle(thermal), threshold_otsu(thermal)}
    assert low <= high


@pytest.mark.parametrize("time_of_day", ["day", "night"])
def test_trf_thesis_is_colour_or_index_and_the_genetic_region(time_of_day):
    visual, thermal, truth = _scene(time_of_day)
    result = trf_thesis_details(visual, thermal, time_of_day=time_of_day, seed=0)
    np.testing.assert_array_equal(result.mndvi_mask, result.colour | result.index_mask)
    np.testing.assert_array_equal(result.mask, result.mndvi_mask & result.thermal_region)
    np.testing.assert_array_equal(
        result.thermal_region, result.clusters.labels == result.vegetation_cluster
    )
    brightness = result.clusters.centres.mean(axis=1)
    pick = np.argmin if time_of_day == "day" else np.argmax
    assert result.vegetation_cluster == int(pick(brightness))
    assert result.clusters.gate == result.band
    # The colour selection takes the brown paint as well as the leaves.
    assert result.colour[truth].all() and result.colour[10:30, 35:55].all()


def test_trf_thesis_rejects_auto_and_bad_frames():
    visual, thermal, _ = _scene()
    with pytest.raises(ValueError, match="'day' or 'night'"):
        trf_thesis_details(visual, thermal, time_of_day="auto")
    with pytest.raises(ValueError, match="register or resize"):
        trf_thesis_details(visual, thermal[:, :30])
