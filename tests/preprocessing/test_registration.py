"""register_pair recovers known transforms across spectra and polarity, and refuses noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from preprocessing.planar_transforms import MODELS, mean_corner_error
from preprocessing.registration import RegistrationOptions, register_pair
from tests.preprocessing.registration_cases import (
    generator_pair,
    similarity,
    synthetic_scene,
    warped_thermal,
)

SHAPE = (180, 240)
TRUTHS = {
    "translation": np.array([[1.0, 0, 6.3], [0, 1.0, -4.7], [0, 0, 1.0]]),
    "similarity": similarity(SHAPE, 4.0, 1.04, (5.5, -3.2)),
    "affine": np.array([[1.03, 0.04, -4.0], [-0.02, 0.97, 3.5], [0, 0, 1.0]]),
    "homography": np.array([[1.02, 0.03, -3.0], [-0.01, 0.99, 2.0], [4e-5, -3e-5, 1.0]]),
}


@pytest.mark.parametrize("model", MODELS)
def test_known_warp_with_inverted_polarity_is_recovered(model):
    visual = synthetic_scene(SHAPE, seed=1)
    thermal = warped_thermal(visual, TRUTHS[model])
    result = register_pair(visual, thermal, model)
    assert result.trustworthy, result.refusal
    assert mean_corner_error(result.matrix, TRUTHS[model], SHAPE) < 0.1
    assert result.correlation > 0.9


def test_tens_of_pixels_and_ten_degrees_converge():
    shape = (240, 320)
    visual = synthetic_scene(shape, seed=2)
    truth = similarity(shape, -10.0, 0.92, (26.0, -21.0))
    result = register_pair(visual, warped_thermal(visual, truth), "similarity")
    assert result.trustworthy, result.refusal
    assert mean_corner_error(result.matrix, truth, shape) < 0.2


def test_a_thermal_frame_of_another_size_maps_its_own_pixels():
    visual = synthetic_scene(SHAPE, seed=3)
    truth = similarity(SHAPE, 2.0, 1.0, (3.0, 2.0))
    small = (SHAPE[0] // 2, SHAPE[1] // 2)
    thermal = cv2.resize(
        warped_thermal(visual, truth), (small[1], small[0]), interpolation=cv2.INTER_AREA
    )
    result = register_pair(visual, thermal, "similarity")
    # thermal pixel -> full-size thermal pixel (cv2.resize's pixel centres) -> visual pixel
    half_to_full = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1.0]])
    assert result.thermal_shape == small
    assert mean_corner_error(result.matrix, truth @ half_to_full, small) < 0.3


@pytest.mark.slow
@pytest.mark.parametrize("time_of_day", ["day", "night"])
def test_generator_misregistered_pairs_are_recovered(time_of_day):
    errors, before = [], []
    for scene_seed in range(3):
        visual, thermal, truth, _ = generator_pair(scene_seed, 40 + scene_seed, time_of_day)
        result = register_pair(visual, thermal, "similarity")
        assert result.trustworthy, result.refusal
        errors.append(mean_corner_error(result.matrix, truth, thermal.shape))
        before.append(mean_corner_error(np.eye(3), truth, thermal.shape))
    assert min(before) > 1.0  # the generator did misregister them
    # by day < 0.5 px per pair; by night (dim, noisy colour frames) per pair < 1 px, and the
    # rig's median of several pairs < 0.5 px (test_rig_registration)
    assert max(errors) < (0.5 if time_of_day == "day" else 1.0), errors


@pytest.mark.parametrize("model", MODELS)
def test_unrelated_frames_are_refused(model):
    rng = np.random.default_rng(5)
    visual = synthetic_scene((240, 320), seed=4)
    for noise in (
        rng.uniform(0, 255, (240, 320)).astype(np.float32),
        cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 3),
    ):
        result = register_pair(visual, noise, model)
        assert not result.trustworthy
        assert result.refusal


def test_refusal_thresholds_are_the_options():
    visual = synthetic_scene(SHAPE, seed=1)
    thermal = warped_thermal(visual, TRUTHS["similarity"])
    strict = register_pair(
        visual, thermal, "similarity", RegistrationOptions(min_correlation=0.999)
    )
    assert strict.refusal is not None and "edge correlation" in strict.refusal


@pytest.mark.parametrize(
    ("visual", "thermal", "model", "match"),
    [
        (np.zeros((32, 32)), np.zeros((32, 32)), "projective", "unknown registration model"),
        (np.zeros((8, 32)), np.zeros((32, 32)), "affine", "needs >= 16 px"),
        (np.zeros((32, 32)), np.full((32, 32), np.nan), "affine", "NaN"),
        (np.zeros((32, 32, 2)), np.zeros((32, 32)), "affine", r"\(H, W\) grey"),
    ],
)
def test_bad_input_is_refused_with_a_reason(visual, thermal, model, match):
    with pytest.raises(ValueError, match=match):
        register_pair(visual, thermal, model)
