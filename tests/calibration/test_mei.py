"""The Mei model: closed forms, Jacobians against finite differences, round trips, degeneracies."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.mei import (
    MeiCamera,
    project_points,
    rodrigues,
    rotation_and_left_jacobian,
    rotation_to_rvec,
    unproject_points,
)

K = np.array([[400.0, 0.7, 630.0], [0.0, 410.0, 430.0], [0.0, 0.0, 1.0]])
D5 = np.array([-0.05, 0.012, 0.002, -0.004, 0.003])


def _points(n=40, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3))
    X[:, 2] = np.abs(X[:, 2]) * 0.5 - 0.1  # some below the equator, all imaged for xi ~ 1
    return X


def test_pinhole_special_case():
    # xi = 0 and no distortion: u = fx X/Z + skew Y/Z + cx
    X = np.array([[0.2, -0.1, 2.0], [1.0, 0.5, 4.0]])
    uv, valid = project_points(MeiCamera(K, 0.0, np.zeros(4)), X)
    expected = np.stack(
        [
            K[0, 0] * X[:, 0] / X[:, 2] + K[0, 1] * X[:, 1] / X[:, 2] + K[0, 2],
            K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2],
        ],
        1,
    )
    np.testing.assert_allclose(uv, expected, rtol=1e-12)
    assert valid.all()


def test_parabolic_known_value():
    # xi = 1: a point on the horizon (z = 0) lands at radius fx from the principal point
    uv, _ = project_points(MeiCamera(np.diag([100.0, 100.0, 1.0]), 1.0), np.array([3.0, 0.0, 0.0]))
    np.testing.assert_allclose(uv, [100.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("terms", [4, 5])
def test_jacobians_match_finite_differences(terms):
    X = _points()
    D = D5[:terms]
    xi = 1.05
    camera = MeiCamera(K, xi, D)
    _, valid, d_points, d_intr = project_points(camera, X, return_jacobians=True)
    assert valid.all()
    h = 1e-6
    numeric = np.stack(
        [
            (project_points(camera, X + e)[0] - project_points(camera, X - e)[0]) / (2 * h)
            for e in np.eye(3) * h
        ],
        -1,
    )
    np.testing.assert_allclose(d_points, numeric, rtol=1e-5, atol=1e-4)
    vector = camera.vector

    def project(v):
        return project_points(MeiCamera.from_vector(v, 5), X)[0]

    steps = np.maximum(np.abs(vector), 1e-2) * 1e-6
    numeric = np.stack(
        [
            (project(vector + s * e) - project(vector - s * e)) / (2 * s)
            for s, e in zip(steps, np.eye(11), strict=True)
        ],
        -1,
    )
    np.testing.assert_allclose(d_intr, numeric, rtol=1e-5, atol=1e-3)


def test_rodrigues_matches_opencv_and_inverts():
    rng = np.random.default_rng(1)
    rvecs = np.vstack([rng.normal(size=(6, 3)), [[0.0, 0.0, 0.0]], [[1e-9, 0.0, 0.0]]])
    R = rodrigues(rvecs)
    for rv, Ri in zip(rvecs, R, strict=True):
        np.testing.assert_allclose(Ri, cv2.Rodrigues(rv)[0], atol=1e-12)
    back = rodrigues(rotation_to_rvec(R))
    np.testing.assert_allclose(back, R, atol=1e-10)
    near_pi = np.array([np.pi - 1e-8, 0.0, 0.0])
    np.testing.assert_allclose(
        rodrigues(rotation_to_rvec(rodrigues(near_pi))), rodrigues(near_pi), atol=1e-7
    )


@pytest.mark.parametrize("rvec", [[0.3, -0.2, 0.9], [1e-7, 0.0, 0.0], [2.0, 1.0, -0.5]])
def test_left_jacobian_gives_rotation_derivative(rvec):
    rvec = np.array(rvec)
    X = np.array([0.4, -1.2, 0.7])
    RX = rodrigues(rvec) @ X
    skew = np.array([[0, -RX[2], RX[1]], [RX[2], 0, -RX[0]], [-RX[1], RX[0], 0]])
    analytic = -skew @ rotation_and_left_jacobian(rvec)[1]
    h = 1e-6
    numeric = np.stack(
        [(rodrigues(rvec + e) @ X - rodrigues(rvec - e) @ X) / (2 * h) for e in np.eye(3) * h], 1
    )
    np.testing.assert_allclose(analytic, numeric, atol=1e-8)


@pytest.mark.parametrize("xi", [0.0, 0.8, 1.05])
def test_unproject_inverts_project(xi):
    X = _points(seed=2)
    X[:, 2] = np.abs(X[:, 2]) + 1.5  # within the field where the distortion is invertible
    camera = MeiCamera(K, xi, D5)
    uv, valid = project_points(camera, X)
    rays, ok = unproject_points(camera, uv)
    assert valid.all() and ok.all()
    np.testing.assert_allclose(rays, X / np.linalg.norm(X, axis=1, keepdims=True), atol=1e-9)


def test_principal_point_lifts_to_the_axis():
    camera = MeiCamera(K, 0.9, D5)
    rays, ok = unproject_points(camera, np.array([[K[0, 2], K[1, 2]]]))
    assert ok.all()
    np.testing.assert_allclose(rays[0], [0.0, 0.0, 1.0], atol=1e-15)
    uv, valid = project_points(camera, np.array([0.0, 0.0, 2.0]))
    assert valid and np.allclose(uv, K[:2, 2])


def test_points_behind_the_mirror_are_flagged():
    # Xs_z + xi <= 0: directly behind (z < 0 on the axis), and the sphere centre itself
    X = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.1, 0.0, -1.0], [0.0, 0.1, 1.0]])
    camera = MeiCamera(K, 0.9, np.zeros(4))
    uv, valid = project_points(camera, X)
    assert valid.tolist() == [False, False, False, True]
    assert np.isnan(uv[:3]).all() and np.isfinite(uv[3]).all()
    _, valid, d_points, _ = project_points(camera, X, return_jacobians=True)
    assert np.isfinite(d_points[3]).all()


def test_pixels_outside_the_model_image_do_not_lift():
    # xi > 1: normalised radius beyond 1/sqrt(xi^2 - 1) has no ray
    xi = 1.5
    Kp = np.array([[400.0, 0.0, 600.0], [0.0, 400.0, 400.0], [0.0, 0.0, 1.0]])
    pixels = np.array([[600.0 + 400.0 * 2.0, 400.0], [600.0 + 400.0 * 0.5, 400.0]])
    rays, ok = unproject_points(MeiCamera(Kp, xi, np.zeros(4)), pixels)
    assert ok.tolist() == [False, True]
    assert np.isnan(rays[0]).all() and np.isclose(np.linalg.norm(rays[1]), 1.0)


def test_distortion_size_is_validated():
    with pytest.raises(ValueError, match="4 .* or 5"):
        MeiCamera(K, 1.0, np.zeros(3))
