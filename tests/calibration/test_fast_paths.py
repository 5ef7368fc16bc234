"""The fast paths behind dsc/dsc4 give what the general code gives.

``_project_vectorised`` (the bundle adjustment's point-contiguous projection) against
``project_points``; the closed-form four-point poses of ``rough_start`` against its DLT
fallback; the one-call stacking of equal-sized views against the ragged path; the norm-bound
shortcut of the intrinsic covariance against the eigenvalue test.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration import dsc
from calibration.bundle_adjustment import (
    _inverse_if_well_conditioned,
    check_planar_board,
    stack_views,
)
from calibration.mei import MeiCamera, _project_vectorised, project_points
from calibration.simulator import simulate_views


@pytest.mark.parametrize("skew", [0.0, 0.8])
@pytest.mark.parametrize(
    "distortion", [[-0.05, 0.01, 0.002, -0.004], [-0.05, 0.01, 0.002, -0.004, 0.003]]
)
def test_project_vectorised_matches_project_points(skew, distortion):
    rng = np.random.default_rng(3)
    points = rng.normal(size=(120, 3))
    points[:, 2] += 0.3  # a few behind the mirror
    points[0] = 0.0  # the sphere centre
    camera = MeiCamera(
        np.array([[400.0, skew, 630.0], [0, 410.0, 430.0], [0, 0, 1]]), 0.95, distortion
    )
    uv, valid, d_points, d_intr = project_points(camera, points, return_jacobians=True)
    assert 0 < valid.sum() < len(points)
    columns = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10])
    uv2, valid2, d_points2, d_intr2 = _project_vectorised(points.T.copy(), camera.vector, columns)
    np.testing.assert_array_equal(valid2, valid)
    np.testing.assert_array_equal(np.isnan(uv2.T), np.isnan(uv))
    np.testing.assert_allclose(uv2.T[valid], uv[valid], rtol=1e-13, atol=1e-9)
    scale = np.abs(d_points[valid]).max()
    np.testing.assert_allclose(
        d_points2.transpose(2, 1, 0)[valid], d_points[valid], atol=1e-12 * scale
    )
    scale = np.abs(d_intr[valid]).max()
    np.testing.assert_allclose(d_intr2.transpose(2, 1, 0)[valid], d_intr[valid], atol=1e-12 * scale)
    # a subset of columns, in the asked order; values alone
    subset = [5, 0, 9]
    _, _, _, d_subset = _project_vectorised(points.T, camera.vector, subset)
    np.testing.assert_allclose(
        d_subset.transpose(2, 1, 0)[valid], d_intr[valid][..., subset], atol=1e-12 * scale
    )
    uv3, valid3 = _project_vectorised(points.T, camera.vector)
    np.testing.assert_array_equal(uv3, uv2)
    np.testing.assert_array_equal(valid3, valid)


def test_rough_start_closed_form_equals_the_dlt(monkeypatch):
    corners = simulate_views(12, noise_px=0.2, support_bars=(), seed=4).corners
    _, obj4, img4, _ = dsc._four_corner_views(corners)
    camera, rvecs, tvecs = dsc.rough_start(obj4, img4, corners.image_size)

    def degenerate(*args):
        raise np.linalg.LinAlgError("forced")

    monkeypatch.setattr(dsc, "_poses_closed_form", degenerate)  # the fallback path
    camera_dlt, rvecs_dlt, tvecs_dlt = dsc.rough_start(obj4, img4, corners.image_size)
    assert camera.K[0, 0] == pytest.approx(camera_dlt.K[0, 0], rel=1e-12)
    np.testing.assert_allclose(rvecs, rvecs_dlt, atol=1e-9)
    np.testing.assert_allclose(tvecs, tvecs_dlt, rtol=1e-9, atol=1e-12)


def test_stacking_equal_views_matches_ragged_stacking():
    rng = np.random.default_rng(0)
    obj = [rng.normal(size=(4, 3)) for _ in range(5)]
    img = [rng.normal(size=(4, 2)) for _ in range(5)]
    fast = stack_views(obj, img)
    ragged = stack_views(obj + [rng.normal(size=(3, 3))], img + [rng.normal(size=(3, 2))])
    for a, b in zip(fast, ragged, strict=True):
        np.testing.assert_array_equal(a, b[: len(a)])
    assert list(ragged[2][-3:]) == [5, 5, 5]


def test_planar_check_names_the_view_in_both_paths():
    board = np.zeros((4, 3))
    board[:, :2] = [[0, 0], [1, 0], [1, 1], [0, 1]]
    tilted = board.copy()
    tilted[2, 2] = 0.01
    with pytest.raises(ValueError, match="view 'b'.*z != 0"):
        check_planar_board([board, tilted], ["a", "b"])
    # with an empty view, view by view as before: the first offending view is named
    with pytest.raises(ValueError, match="view 'b'.*z != 0"):
        check_planar_board([board, tilted, board[:0]], ["a", "b", "c"])


def test_covariance_shortcut_agrees_with_the_eigenvalues():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(6, 10, 6))
    V = J.transpose(0, 2, 1) @ J  # well conditioned: the norm bound decides
    np.testing.assert_allclose(_inverse_if_well_conditioned(V), np.linalg.inv(V))
    singular = V.copy()
    singular[2] = np.outer(J[2, 0], J[2, 0])  # rank one: eigenvalues decide, None
    assert _inverse_if_well_conditioned(singular) is None
