"""Uncertainties that hold up: noise from the residuals, poses marginalised, the flat valley,
the well-determined quantities and the projection uncertainty."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.bundle_adjustment import _evaluate, _jacobian, _make_problem
from calibration.corner_set import CornerSet
from calibration.corners_io import read_corners
from calibration.mei import INTRINSIC_NAMES
from calibration.mei_calibration import calibrate_mei
from calibration.simulator import IR_CAMERA, simulate_views
from calibration.uncertainty import (
    DERIVED_NAMES,
    estimate_noise,
    fit_uncertainty,
)


def _with_noise(sim, sigmas, seed):
    """The simulation's exact corners with Gaussian noise, per view sigma ``sigmas[v]`` px."""
    rng = np.random.default_rng(seed)
    corners = sim.corners
    return CornerSet(
        object_points=corners.object_points,
        image_points=[
            p + rng.normal(scale=s, size=p.shape)
            for p, s in zip(corners.image_points, sigmas, strict=True)
        ],
        image_size=corners.image_size,
        names=corners.names,
    )


@pytest.fixture(scope="module")
def exact_sim():
    # 12 boards, support-bar occlusion (views of different sizes), no noise yet
    return simulate_views(12, noise_px=0.0, seed=3)


def test_noise_is_estimated_from_the_residuals(exact_sim):
    corners = _with_noise(exact_sim, [0.3] * 12, seed=0)
    unc = fit_uncertainty(calibrate_mei(corners), corners, with_projection=False)
    # SSE / (n_residuals - n_params), not SSE / n_residuals
    n_points = sum(len(p) for p in corners.image_points)
    assert unc.noise.dof == pytest.approx(2 * n_points - 9 - 6 * 12)
    assert unc.noise.sigma_px == pytest.approx(0.3, rel=0.05)
    assert unc.noise.per_view_dof.sum() == pytest.approx(unc.noise.dof)
    assert not unc.noise.per_view and unc.noise.homogeneity_p > 0.01


def test_views_of_different_noise_get_their_own_sigma(exact_sim):
    sigmas = [0.1] * 6 + [0.5] * 6
    corners = _with_noise(exact_sim, sigmas, seed=1)
    unc = fit_uncertainty(calibrate_mei(corners), corners, with_projection=False)
    assert unc.noise.per_view and unc.noise.homogeneity_p < 1e-6
    np.testing.assert_allclose(unc.noise.per_view_sigma_px, sigmas, rtol=0.2)


def test_equal_noise_bartlett_accepts_and_unequal_rejects():
    dof = np.full(10, 100.0)
    assert not estimate_noise(dof * 0.25, dof).per_view
    sse = dof * 0.25
    sse[0] *= 4.0
    assert estimate_noise(sse, dof).per_view
    with pytest.raises(ValueError, match="degrees of freedom"):
        estimate_noise(np.ones(3), np.zeros(3))


def test_independent_noise_leaves_the_expected_neighbour_correlation(exact_sim):
    corners = _with_noise(exact_sim, [0.3] * 12, seed=5)
    unc = fit_uncertainty(calibrate_mei(corners), corners, with_projection=False)
    # the fit's own correlation of neighbours (slightly negative), predicted from the hat matrix
    assert unc.correlation.expected < 0
    assert unc.correlation.correlation == pytest.approx(unc.correlation.expected, abs=0.05)
    assert unc.correlation.p > 0.01 and unc.model == "pooled"


def test_errors_shared_by_neighbouring_corners_are_detected(exact_sim):
    # each board gets a smooth random error field (a bent board) on top of white noise
    rng = np.random.default_rng(6)
    image_points = []
    for obj, img in zip(
        exact_sim.corners.object_points, exact_sim.corners.image_points, strict=True
    ):
        field = rng.normal(scale=0.4, size=(2, 2)) @ np.sin(3.0 * obj[:, :2].T)  # (2, N)
        image_points.append(img + field.T + rng.normal(scale=0.2, size=img.shape))
    corners = CornerSet(exact_sim.corners.object_points, image_points, exact_sim.corners.image_size)
    unc = fit_uncertainty(calibrate_mei(corners), corners, with_projection=False)
    assert unc.correlation.z > 3 and unc.model == "clustered"
    assert unc.to_json()["noise"]["model"] == "clustered"


def test_covariance_marginalises_the_poses(exact_sim):
    corners = _with_noise(exact_sim, [0.3] * 12, seed=2)
    fit = calibrate_mei(corners)
    unc = fit_uncertainty(fit, corners, with_projection=False)
    free = np.isin(INTRINSIC_NAMES, fit.free_parameters)
    problem, x = _make_problem(
        corners.object_points, corners.image_points, fit.camera, fit.rvecs, fit.tvecs, free
    )
    _, _, d_intr, d_pose = _evaluate(problem, x, True)
    J = _jacobian(problem, d_intr, d_pose, sparse=False)
    JtJ = J.T @ J
    nf = int(free.sum())
    marginal = unc.noise.sigma_px**2 * np.linalg.inv(JtJ)[:nf, :nf]
    np.testing.assert_allclose(unc.covariance, marginal, rtol=1e-6)
    conditioned = unc.noise.sigma_px**2 * np.linalg.inv(JtJ[:nf, :nf])
    # holding the poses fixed would understate cx's uncertainty several times over
    assert np.sqrt(conditioned[2, 2]) < 0.5 * np.sqrt(marginal[2, 2])


def test_derived_quantities_and_projection_centre(exact_sim):
    corners = _with_noise(exact_sim, [0.3] * 12, seed=4)
    fit = calibrate_mei(corners)
    unc = fit_uncertainty(fit, corners)
    fx, fy, _, cx, cy, xi = fit.camera.vector[:6]
    assert unc.derived["gamma_x"][0] == pytest.approx(fx / (1 + xi))
    # numeric propagation of gamma_x = fx / (1 + xi)
    i_fx, i_xi = unc.names.index("fx"), unc.names.index("xi")
    g = np.zeros(len(unc.names))
    g[i_fx], g[i_xi] = 1 / (1 + xi), -fx / (1 + xi) ** 2
    assert unc.derived["gamma_x"][1] == pytest.approx(3 * np.sqrt(g @ unc.covariance @ g))
    assert unc.derived["cx"] == pytest.approx((cx, unc.sigma3()["cx"]))
    # at the principal point only cx, cy move the projection
    pp = [unc.names.index("cx"), unc.names.index("cy")]
    expected = 3 * np.sqrt(np.linalg.eigvalsh(unc.covariance[np.ix_(pp, pp)])[-1])
    assert unc.projection.centre == pytest.approx(expected, rel=1e-6)
    assert unc.projection.centre <= unc.projection.observed_worst <= unc.projection.worst
    assert unc.projection.radius_3sigma.shape == (len(unc.projection.v), len(unc.projection.u))


def test_well_conditioned_fit_passes_the_gauss_newton_check():
    sim = simulate_views(25, noise_px=0.2, seed=0)
    unc = fit_uncertainty(calibrate_mei(sim.corners), sim.corners, with_projection=False)
    assert unc.valley.gauss_newton_adequate and unc.valley.members == []
    block = unc.to_json()
    assert all(p["status"] == "well determined" for p in block["parameters"].values())


@pytest.mark.slow
def test_simulator_3sigma_covers_the_true_error_in_99_percent_of_draws(exact_sim):
    # the same camera and boards, 200 independent noise draws; truth known
    truth = dict(
        zip(
            DERIVED_NAMES,
            (
                IR_CAMERA.K[0, 0] / (1 + IR_CAMERA.xi),
                IR_CAMERA.K[1, 1] / (1 + IR_CAMERA.xi),
                IR_CAMERA.K[0, 2],
                IR_CAMERA.K[1, 2],
            ),
            strict=True,
        )
    )
    draws = 200
    covered = dict.fromkeys(DERIVED_NAMES, 0)
    for draw in range(draws):
        corners = _with_noise(exact_sim, [0.3] * 12, seed=100 + draw)
        derived = fit_uncertainty(calibrate_mei(corners), corners, with_projection=False).derived
        for name, (value, sigma3) in derived.items():
            covered[name] += abs(value - truth[name]) <= sigma3
    coverage = {name: n / draws for name, n in covered.items()}
    # measured: 99.5 % (gamma_x, gamma_y, cx) and 100 % (cy) of 200 draws; the normalised errors
    # have standard deviations 0.93-1.0 (3 sigma: 99.7 % expected)
    assert min(coverage.values()) >= 0.99, coverage


@pytest.mark.shared
def test_real_corners_report_the_flat_valley(shared):
    corners = read_corners(shared / "data/omnicalib/omni_calib_data.xml")
    unc = fit_uncertainty(calibrate_mei(corners), corners)
    block = unc.to_json()
    # measured: condition ~1e4, the refitted SSE rises 6-14x more than Gauss-Newton predicts
    assert not unc.valley.gauss_newton_adequate
    assert {"fx", "xi", "k1"} <= set(unc.valley.members)
    assert block["parameters"]["fx"]["3sigma"] is None
    assert block["parameters"]["fx"]["status"].startswith("poorly determined (flat valley along")
    assert {"cx", "cy"}.isdisjoint(unc.valley.members)
    # views differ (Bartlett p ~ 1e-39) and neighbouring corners' residuals are correlated
    # (measured +0.058 against the -0.053 independent noise leaves, z = 5.2)
    assert unc.noise.per_view and block["noise"]["model"] == "clustered"
    assert (
        block["noise"]["neighbour_correlation"]
        > 0
        > block["noise"]["neighbour_correlation_expected"]
    )
    # measured: gamma to 0.75 % (1.5 px), the principal point to 4.6 / 4.0 px (3 sigma)
    assert block["derived"]["gamma_x"]["3sigma"] < 0.01 * block["derived"]["gamma_x"]["value"]
    assert block["derived"]["cx"]["3sigma"] < 6.0
    projection = block["projection_3sigma_px"]
    # measured: 4.6 px at the centre, 4.9 px at worst where corners were observed
    assert projection["centre"] <= projection["observed_worst"] < 6.0
