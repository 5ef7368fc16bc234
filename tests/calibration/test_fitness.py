"""The thesis's scores (RCA eq. 13, eps_d eq. 14, f eq. 12) on hand-worked examples, and the
kit's board-distance error and weighted fitness."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.fitness import (
    board_mean_points,
    eps_d,
    fitness_f,
    mean_relative_distance_error,
    pareto_front,
    rca,
    rca_ratios,
    rca_score,
    relative_distance_errors,
    weighted_fitness,
)


def test_relative_distance_errors_and_their_mean_known_answer():
    measured = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 4.0]])
    estimated = measured + np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.2], [0.3, 0.4, 0.0]])
    np.testing.assert_allclose(relative_distance_errors(estimated, measured), [0.1, 0.1, 0.125])
    assert mean_relative_distance_error(estimated, measured) == pytest.approx(
        (0.1 + 0.1 + 0.125) / 3
    )
    assert mean_relative_distance_error(measured, measured) == 0.0


def test_mean_relative_distance_error_is_scale_free():
    rng = np.random.default_rng(0)
    measured = rng.normal(size=(10, 3)) + 3.0
    estimated = measured + rng.normal(scale=0.05, size=(10, 3))
    assert mean_relative_distance_error(1000.0 * estimated, 1000.0 * measured) == pytest.approx(
        mean_relative_distance_error(estimated, measured)
    )


@pytest.mark.parametrize(
    ("estimated", "measured", "match"),
    [
        (np.zeros((3, 3)), np.ones((2, 3)), "differ in shape"),
        (np.zeros((3, 2)), np.ones((3, 2)), r"\(N, 3\)"),
        (np.full((1, 3), np.nan), np.ones((1, 3)), "NaN"),
        (
            np.ones((2, 3)),
            np.array([[1.0, 1, 1], [0, 0, 0]]),
            r"measured positions \[1\] are at the origin",
        ),
    ],
)
def test_mean_relative_distance_error_errors(estimated, measured, match):
    with pytest.raises(ValueError, match=match):
        mean_relative_distance_error(estimated, measured)


def test_weighted_fitness_known_answer_and_weights():
    # Defaults: 1 % of relative error, 1 px and 1 s are one unit each; equal weights.
    assert weighted_fitness(0.02, 0.5, 0.5) == pytest.approx((2.0 + 0.5 + 0.5) / 3)
    assert weighted_fitness(0.02, 0.5, 0.5, weights=(1, 0, 0)) == pytest.approx(2.0)
    assert weighted_fitness(0.0, 3.0, 1.0, weights=(0, 1, 1), scales=(1, 2, 4)) == pytest.approx(
        0.875
    )
    assert weighted_fitness(0.01, 1.0, 1.0) < weighted_fitness(0.01, 2.0, 1.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"distance_error": -0.1, "eps": 1.0, "t": 1.0}, "finite and >= 0"),
        ({"distance_error": 0.1, "eps": np.nan, "t": 1.0}, "finite and >= 0"),
        ({"distance_error": 0.1, "eps": 1.0, "t": 1.0, "weights": (0, 0, 0)}, "not all 0"),
        (
            {"distance_error": 0.1, "eps": 1.0, "t": 1.0, "weights": (1, -1, 1)},
            "weights must be >= 0",
        ),
        ({"distance_error": 0.1, "eps": 1.0, "t": 1.0, "scales": (1, 0, 1)}, "scales must be > 0"),
        ({"distance_error": 0.1, "eps": 1.0, "t": 1.0, "weights": (1, 1)}, "3 values each"),
    ],
)
def test_weighted_fitness_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        weighted_fitness(**kwargs)


def test_pareto_front():
    objectives = np.array(
        [
            [0.01, 0.9, 0.2],  # front
            [0.02, 0.5, 0.1],  # front
            [0.02, 0.9, 0.2],  # dominated by row 0
            [0.01, 0.9, 0.2],  # equal to row 0: neither dominates
            [0.03, 0.4, 5.0],  # front (best eps)
        ]
    )
    assert pareto_front(objectives).tolist() == [True, True, False, True, True]
    with pytest.raises(ValueError, match="NaN"):
        pareto_front([[np.nan, 1.0]])
    with pytest.raises(ValueError, match=r"\(M, K\)"):
        pareto_front([1.0, 2.0])


# --------------------------------------------------------------------------------------------
# the thesis's scores, worked by hand

CENTER = (100.0, 100.0)
# board A: measured 30 px right, 40 px up (r 50, bearing atan(30/40) = 36.87 deg); calibrated
# on the same bearing at r 60 -> RR 1.2, RA 1.
# board B: measured 50 px down (r 50, bearing 180); calibrated 40 px left (r 40, bearing 270)
# -> RR 0.8, RA 1.5.
MEASURED = [[130.0, 60.0], [100.0, 150.0]]
CALIBRATED = [[136.0, 52.0], [60.0, 100.0]]


def test_rca_ratios_and_rca_hand_worked():
    rr, ra = rca_ratios(CALIBRATED, MEASURED, CENTER)
    np.testing.assert_allclose(rr, [1.2, 0.8])
    np.testing.assert_allclose(ra, [1.0, 1.5])
    # RR = 1.0, RA = 1.25 -> RCA = 1.125, |RCA - 1| = 0.125
    assert rca(CALIBRATED, MEASURED, CENTER) == pytest.approx(1.125)
    assert rca_score(rca(CALIBRATED, MEASURED, CENTER)) == pytest.approx(0.125)
    assert rca(MEASURED, MEASURED, CENTER) == 1.0


def test_rca_uses_the_board_mean_points():
    # the mean of a board's corners is its point in eq. 13 (gridInfo.x_mean, paramEst.y_mean)
    corners = [np.array([[120.0, 50.0], [140.0, 70.0]]), np.array([[90.0, 150.0], [110.0, 150.0]])]
    np.testing.assert_allclose(board_mean_points(corners), MEASURED)


@pytest.mark.parametrize(
    ("calibrated", "measured", "match"),
    [
        ([[1.0, 2.0]], [[1.0, 2.0], [3.0, 4.0]], "differ in shape"),
        ([[100.0, 50.0]], [[100.0, 50.0]], r"bearing 0"),  # straight up: RA divides by 0
        ([[100.0, 50.0]], [[100.0, 100.0]], r"at the centre"),
        ([[np.nan, 1.0]], [[120.0, 100.0]], "NaN"),
        ([[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0]], r"\(N, 2\)"),
    ],
)
def test_rca_ratios_errors(calibrated, measured, match):
    with pytest.raises(ValueError, match=match):
        rca_ratios(calibrated, measured, CENTER)


def test_eps_d_is_the_mean_distance_not_the_rms():
    residuals = [[3.0, 4.0], [0.0, 1.0]]
    assert eps_d(residuals) == pytest.approx((5.0 + 1.0) / 2)  # A.6: mean(sqrt(ex^2 + ey^2))
    assert eps_d(np.array(residuals)) == pytest.approx(3.0)
    # per board lists pool all points, whatever their count
    assert eps_d([np.array([[3.0, 4.0]]), np.array([[0.0, 1.0], [0.0, 0.0]])]) == pytest.approx(2.0)
    rms = np.sqrt((25.0 + 1.0) / 2)
    assert eps_d(residuals) < rms
    with pytest.raises(ValueError, match="NaN"):
        eps_d([[np.nan, 0.0]])
    with pytest.raises(ValueError, match="empty"):
        eps_d([])


def test_fitness_f_is_the_unweighted_euclidean_norm():
    assert fitness_f(0.0, 3.0, 4.0) == pytest.approx(5.0)
    assert fitness_f(0.125, 0.0, 0.0) == pytest.approx(0.125)
    assert fitness_f(0.125, 3.0, 4.0) == pytest.approx(np.sqrt(0.125**2 + 25.0))
    with pytest.raises(ValueError, match="finite and >= 0"):
        fitness_f(-0.1, 1.0, 1.0)
    with pytest.raises(ValueError, match="finite and >= 0"):
        fitness_f(0.1, np.inf, 1.0)
