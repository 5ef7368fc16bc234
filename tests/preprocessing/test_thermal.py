"""Known-answer tests of the thermal histogram, thresholds, band and region growing."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from preprocessing.thermal import (
    histogram,
    in_band,
    infer_time_of_day,
    night_band,
    region_grow,
    thermal_region,
    threshold_multiotsu,
    threshold_otsu,
    threshold_triangle,
    vegetation_band,
    within_class_variance,
)


def _bimodal(rng, shape=(40, 50), cool=60.0, warm=180.0, fraction=0.4):
    values = np.where(rng.random(shape) < fraction, cool, warm) + rng.normal(0, 12, shape)
    return np.clip(values, 0, 255).astype(np.uint8)


def test_histogram_known_answer():
    image = np.array([[0, 1, 1], [3, 3, 3]], np.uint8)
    counts, edges = histogram(image)
    assert counts[:4].tolist() == [1, 2, 0, 3] and counts.sum() == 6
    assert edges[0] == -0.5 and edges[-1] == 255.5


def test_within_class_variance_matches_direct_definition():
    rng = np.random.default_rng(3)
    image = _bimodal(rng, (10, 12))
    counts, edges = histogram(image)
    centres = 0.5 * (edges[:-1] + edges[1:])
    within = within_class_variance(counts, centres)
    values = image.ravel().astype(np.float64)
    for k in (50, 100, 120, 200):
        low, high = values[values <= k], values[values > k]
        direct = (low.size * low.var() + high.size * high.var()) / values.size
        assert within[k] == pytest.approx(direct, rel=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_otsu_equals_opencv_and_brute_force(seed):
    rng = np.random.default_rng(seed)
    image = _bimodal(rng, cool=rng.uniform(30, 100), warm=rng.uniform(140, 220))
    level, _ = cv2.threshold(image, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    assert threshold_otsu(image) == level + 0.5
    values = image.ravel().astype(np.float64)
    best = min(
        range(int(values.min()), int(values.max())),
        key=lambda k: (
            values[values <= k].var() * (values <= k).sum()
            + values[values > k].var() * (values > k).sum()
        ),
    )
    assert threshold_otsu(image) == best + 0.5


def test_otsu_on_float_and_constant_frames():
    image = np.array([[0.1, 0.1, 0.9, 0.9]], np.float32)
    threshold = threshold_otsu(image)
    assert 0.1 < threshold < 0.9
    with pytest.raises(ValueError, match="single grey level"):
        threshold_otsu(np.full((3, 3), 7, np.uint8))


def test_triangle_threshold_is_opencvs_and_separates_a_tail():
    rng = np.random.default_rng(0)
    image = np.clip(rng.normal(50, 5, (60, 60)), 0, 255).astype(np.uint8)
    image[:6, :6] = 200  # a small warm object
    level, _ = cv2.threshold(image, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_TRIANGLE)
    threshold = threshold_triangle(image)
    assert threshold == level + 0.5
    assert 50 < threshold < 200
    as_float = threshold_triangle(image.astype(np.float32))
    assert 50 < as_float < 200


@pytest.mark.parametrize("tail_above_the_peak", [True, False])
def test_triangle_threshold_equals_opencv_on_both_tails_and_from_a_histogram(tail_above_the_peak):
    rng = np.random.default_rng(7)
    for _ in range(20):
        image = np.clip(rng.normal(rng.uniform(60, 200), 6, (30, 30)), 0, 255).astype(np.uint8)
        image[:4, :4] = rng.integers(0, 40) if not tail_above_the_peak else rng.integers(215, 256)
        level, _ = cv2.threshold(image, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_TRIANGLE)
        assert threshold_triangle(image) == level + 0.5
        counts, edges = histogram(image)
        assert threshold_triangle(hist=counts, edges=edges) == level + 0.5


def test_threshold_functions_take_an_image_or_a_histogram_not_both():
    image = np.array([[10, 10, 100, 100, 200, 200]], np.uint8)
    counts, edges = histogram(image)
    for threshold in (threshold_otsu, threshold_multiotsu, threshold_triangle):
        with pytest.raises(TypeError, match="either image= or hist="):
            threshold(image, hist=counts, edges=edges)
        with pytest.raises(TypeError, match="either image= or hist="):
            threshold()
        with pytest.raises(ValueError, match="needs its bin edges"):
            threshold(hist=counts)
        with pytest.raises(ValueError, match=r"edges \(B \+ 1,\)"):
            threshold(hist=counts, edges=edges[:-1])
    assert threshold_otsu(hist=counts, edges=edges) == threshold_otsu(image) == 100.5
    with pytest.raises(ValueError, match="classes must be >= 2"):
        threshold_multiotsu(image, classes=1)
    with pytest.raises(ValueError, match="needs high="):
        night_band(hist=counts, edges=edges)
    assert night_band(hist=counts, edges=edges, high=200.0) == night_band(image) == (100.5, 200.0)


def test_vegetation_band_polarity():
    rng = np.random.default_rng(1)
    image = _bimodal(rng)
    split = threshold_otsu(image)
    assert vegetation_band(image, "day") == (float(image.min()), split)
    assert vegetation_band(image, "night", split) == (split, float(image.max()))
    with pytest.raises(ValueError, match="'day' or 'night'"):
        vegetation_band(image, "dusk")


def test_region_grow_keeps_only_seeded_components():
    candidates = np.zeros((8, 8), bool)
    candidates[1:3, 1:3] = True  # component A
    candidates[5:7, 5:7] = True  # component B
    candidates[3, 3] = True  # diagonal neighbour of A: joins A with 8-connectivity only
    seeds = np.zeros_like(candidates)
    seeds[1, 1] = True
    seeds[0, 7] = True  # outside the candidates: ignored
    grown8 = region_grow(candidates, seeds, connectivity=8)
    grown4 = region_grow(candidates, seeds, connectivity=4)
    assert grown8.sum() == 5 and not grown8[5:7, 5:7].any()
    assert grown4.sum() == 4 and not grown4[3, 3]


def test_thermal_region_day_and_night_find_the_cool_or_warm_patch():
    background = np.full((40, 40), 150, np.uint8)
    day = background.copy()
    day[10:20, 10:20] = 80  # vegetation cooler by day
    night = background.copy()
    night[10:20, 10:20] = 220  # warmer by night
    truth = np.zeros((40, 40), bool)
    truth[10:20, 10:20] = True
    np.testing.assert_array_equal(thermal_region(day, "day"), truth)
    np.testing.assert_array_equal(thermal_region(night, "night"), truth)
    assert infer_time_of_day(day, truth) == "day"
    assert infer_time_of_day(night, truth) == "night"
    with pytest.raises(ValueError, match="explicitly"):
        infer_time_of_day(day, np.zeros_like(truth))


def test_uniform_histogram_matches_numpy():
    from preprocessing.thermal import uniform_histogram

    rng = np.random.default_rng(4)
    values = rng.uniform(-1, 1, 5000).astype(np.float32)
    values[:3] = (-1.0, 1.0, 0.0)  # both ends and a bin edge
    edges = np.linspace(-1, 1, 257)
    expected, _ = np.histogram(values, bins=edges)
    np.testing.assert_array_equal(uniform_histogram(values, edges), expected)


def test_three_level_otsu_equals_brute_force():
    rng = np.random.default_rng(2)
    values = np.concatenate([rng.normal(m, 7, 100) for m in (40, 110, 200)])
    image = np.clip(values, 0, 255).astype(np.uint8).reshape(15, 20)
    x = image.ravel().astype(np.float64)
    best, best_pair = np.inf, None
    for a in range(int(x.min()), int(x.max())):
        low = x[x <= a]
        if low.size == 0:
            continue
        for b in range(a + 1, int(x.max())):
            mid, high = x[(x > a) & (x <= b)], x[x > b]
            if mid.size == 0 or high.size == 0:
                continue
            within = low.size * low.var() + mid.size * mid.var() + high.size * high.var()
            if within < best - 1e-9:
                best, best_pair = within, (a + 0.5, b + 0.5)
    assert threshold_multiotsu(image, classes=3) == best_pair
    with pytest.raises(ValueError, match="fewer than 3 grey levels"):
        threshold_multiotsu(classes=3, image=np.array([[1, 1, 5, 5]], np.uint8))


def _brute_force_within(x, n_classes):
    """The within-class-variance minimum over every split of the integer levels of x."""
    levels = np.arange(int(x.min()), int(x.max()))
    best, best_cuts = np.inf, None
    for cuts in itertools.combinations(levels, n_classes - 1):
        bounds = [-np.inf, *cuts, np.inf]
        parts = [x[(x > lo) & (x <= hi)] for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
        if any(part.size == 0 for part in parts):
            continue
        within = sum(part.size * part.var() for part in parts)
        if within < best - 1e-9:
            best, best_cuts = within, tuple(c + 0.5 for c in cuts)
    return best_cuts


def test_multi_level_otsu_equals_two_level_image_path_and_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(3):
        values = np.concatenate([rng.normal(m, 9, 300) for m in (30, 90, 150, 220)])
        image = np.clip(values, 0, 255).astype(np.uint8).reshape(30, 40)
        counts, edges = histogram(image)
        assert threshold_multiotsu(hist=counts, edges=edges, classes=2) == (threshold_otsu(image),)
        assert threshold_multiotsu(hist=counts, edges=edges, classes=3) == threshold_multiotsu(
            image, classes=3
        )
    small = np.array([2, 3, 3, 5, 8, 8, 9, 12, 13, 13, 14, 15], np.uint8).reshape(3, 4)
    counts, edges = histogram(small)
    assert threshold_multiotsu(hist=counts, edges=edges, classes=4) == _brute_force_within(
        small.ravel().astype(np.float64), 4
    )
    with pytest.raises(ValueError, match="3 classes cannot be separated"):
        threshold_multiotsu(np.array([[1, 1, 5]], np.uint8), classes=3)


def test_night_band_lies_between_the_ground_and_the_warm_bodies():
    """Night: sky 20 < ground 110 < vegetation 130 << a person 200; the band holds 130 only, also
    with the mixed pixels of a blurred skyline spread thinly between the sky and the ground."""
    rng = np.random.default_rng(6)
    frame = np.full((60, 80), 110.0)
    frame[:15] = 20.0  # the clear sky, the coldest surface
    vegetation, person = np.zeros(frame.shape, bool), np.zeros(frame.shape, bool)
    vegetation[30:50, 10:40] = True
    person[25:55, 60:68] = True
    frame[vegetation] = 130.0  # slightly warmer than the ground
    frame[person] = 200.0  # far warmer than both
    frame[15:23] = np.linspace(25.0, 105.0, 80)  # sky and skyline mixed by the blur
    frame = np.clip(frame + rng.normal(0, 2, frame.shape), 0, 255).astype(np.uint8)
    for image, sees_sky, veg, warm in (
        (frame, True, vegetation, person),
        (frame[23:], False, vegetation[23:], person[23:]),  # the ground alone
    ):
        band = night_band(image, sees_sky=sees_sky)
        inside = in_band(image, band)
        assert inside[veg].mean() > 0.95, band
        assert not inside[warm].any() and inside[~veg & ~warm].mean() < 0.01, band
    # Four classes (no class for the mixed pixels) would merge the ground with the vegetation.
    four = threshold_multiotsu(frame, classes=4)
    assert in_band(frame, four[-2:])[~vegetation & ~person].mean() > 0.3, four
    assert vegetation_band(frame, "night", n_classes=3) == night_band(frame)
    assert vegetation_band(frame, "night", n_classes=2) == night_band(frame, sees_sky=False)
    no_sky = frame[23:]
    # The two-class rule of old: the warmest class is the person, not the vegetation.
    old = in_band(no_sky, (threshold_otsu(no_sky), float(no_sky.max())))
    assert old[person[23:]].all() and old[vegetation[23:]].mean() < 0.05
    # Two grey levels: no warm body to leave out; the band is the warm class.
    two = np.array([[100, 100, 150, 150]], np.uint8)
    assert night_band(two) == (100.5, 150.0)
