"""A fixed rig: the median over pairs is robust to a bad pair, and flags it."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing.planar_transforms import mean_corner_error
from preprocessing.registration import PairRegistration, register_pair
from preprocessing.rig_registration import combine_registrations
from tests.preprocessing.registration_cases import generator_pair


def _pair(shift_x: float, refusal: str | None = None) -> PairRegistration:
    matrix = np.array([[1.0, 0, shift_x], [0, 1.0, 2.0], [0, 0, 1.0]])
    return PairRegistration(matrix, "similarity", 0.6, 0.1, (48, 64), (48, 64), refusal)


def test_the_median_ignores_one_wrong_pair_and_names_it():
    pairs = {"a": _pair(3.0), "b": _pair(3.2), "c": _pair(2.8), "d": _pair(40.0)}
    rig = combine_registrations(pairs)
    assert rig.matrix[0, 2] == pytest.approx(3.1, abs=1e-6)  # median of 2.8, 3.0, 3.2, 40
    assert set(rig.refusals) == {"d"}
    assert "from the rig's" in rig.refusals["d"]
    assert rig.rig_residuals_px["d"] == pytest.approx(36.9, abs=1e-6)


def test_pairs_refused_on_their_own_stay_out_of_the_median():
    pairs = {"a": _pair(3.0), "b": _pair(3.0), "bad": _pair(90.0, "edge correlation 0.1")}
    rig = combine_registrations(pairs)
    assert rig.matrix[0, 2] == pytest.approx(3.0)
    assert rig.refusals == {"bad": "edge correlation 0.1"}


def test_no_trustworthy_pair_or_mixed_geometry_is_an_error():
    with pytest.raises(ValueError, match="no trustworthy pair"):
        combine_registrations({"x": _pair(1.0, "noise")})
    other = PairRegistration(np.eye(3), "similarity", 0.6, 0.1, (48, 64), (24, 32))
    with pytest.raises(ValueError, match="one rig has one geometry"):
        combine_registrations({"a": _pair(1.0), "b": other})
    with pytest.raises(ValueError, match="at least one pair"):
        combine_registrations({})


@pytest.mark.slow
@pytest.mark.parametrize("time_of_day", ["day", "night"])
def test_a_generator_rig_is_recovered_to_half_a_pixel(time_of_day):
    # one misregistration (same seed) seen in six scenes: a fixed rig
    pairs, truth, errors = {}, None, {}
    for scene_seed in range(6):
        visual, thermal, truth, _ = generator_pair(scene_seed, 7, time_of_day)
        pairs[scene_seed] = register_pair(visual, thermal, "similarity")
        errors[scene_seed] = mean_corner_error(pairs[scene_seed].matrix, truth, (240, 640))
    rig = combine_registrations(pairs)
    assert len(rig.refusals) <= 2, rig.refusals
    # every refused pair was wrong (a dim night frame can fool the global search), none kept was
    assert all(errors[name] > 5.0 for name in rig.refusals), (errors, rig.refusals)
    assert all(errors[name] < 1.0 for name in pairs if name not in rig.refusals), errors
    assert mean_corner_error(rig.matrix, truth, (240, 640)) < 0.5
