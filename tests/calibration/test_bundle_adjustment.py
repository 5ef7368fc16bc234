"""Bundle adjustment: poses from rays, the sparsity pattern, and the three solvers agreeing."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.bundle_adjustment import (
    _evaluate,
    _jacobian,
    _make_problem,
    bundle_adjust,
    fit_poses,
    free_intrinsics_mask,
    intrinsic_covariance,
    jacobian_sparsity,
    poses_from_rays,
    rms_of,
)
from calibration.mei import MeiCamera, project_points, rodrigues
from calibration.simulator import IR_CAMERA, board_points, simulate_views


def test_poses_from_rays_recovers_exact_poses():
    sim = simulate_views(4, noise_px=0.0, support_bars=(), seed=3)
    obj = np.stack(sim.corners.object_points)
    rays = np.einsum("vij,vnj->vni", rodrigues(sim.rvecs), obj) + sim.tvecs[:, None, :]
    rvecs, tvecs = poses_from_rays(obj, rays / np.linalg.norm(rays, axis=-1, keepdims=True))
    np.testing.assert_allclose(rodrigues(rvecs), rodrigues(sim.rvecs), atol=1e-9)
    np.testing.assert_allclose(tvecs, sim.tvecs, atol=1e-9)


def test_fit_poses_with_known_intrinsics_is_exact():
    sim = simulate_views(3, noise_px=0.0, seed=4)
    rvecs, tvecs, residuals = fit_poses(
        sim.corners.object_points, sim.corners.image_points, IR_CAMERA
    )
    assert rms_of(residuals) < 1e-8
    np.testing.assert_allclose(tvecs, sim.tvecs, atol=1e-8)


def test_sparsity_pattern_covers_the_analytic_jacobian():
    sim = simulate_views(3, noise_px=0.2, seed=5)
    free = free_intrinsics_mask(5, fix_skew=False)
    problem, x0 = _make_problem(
        sim.corners.object_points, sim.corners.image_points, IR_CAMERA, sim.rvecs, sim.tvecs, free
    )
    _, _, d_intr, d_pose = _evaluate(problem, x0, True)
    J = _jacobian(problem, d_intr, d_pose, sparse=False)
    pattern = jacobian_sparsity(
        problem.view_of_point, problem.n_views, problem.n_free_intrinsics
    ).toarray()
    assert J.shape == pattern.shape
    assert np.all(pattern[J != 0] == 1)
    # each row touches the intrinsics and exactly one view's 6 pose columns
    assert np.all(pattern.sum(axis=1) == problem.n_free_intrinsics + 6)
    sparse = _jacobian(problem, d_intr, d_pose, sparse=True).toarray()
    np.testing.assert_array_equal(sparse, J)


def _small_problem():
    sim = simulate_views(4, noise_px=0.3, seed=6)
    obj = [o[::3] for o in sim.corners.object_points]
    img = [p[::3] for p in sim.corners.image_points]
    start = MeiCamera(IR_CAMERA.K * [[1.03], [0.98], [1.0]], IR_CAMERA.xi * 1.05, IR_CAMERA.D * 0.5)
    return obj, img, start, sim


@pytest.mark.parametrize(
    ("solver", "jacobian"), [("lm", "analytic"), ("trf", "analytic"), ("trf", "numeric")]
)
def test_solvers_reach_the_same_minimum(solver, jacobian):
    obj, img, start, sim = _small_problem()
    free = free_intrinsics_mask(4)
    reference = bundle_adjust(obj, img, start, sim.rvecs, sim.tvecs, free, solver="schur")
    other = bundle_adjust(
        obj, img, start, sim.rvecs, sim.tvecs, free, solver=solver, jacobian=jacobian
    )
    cost_ref, cost = reference[3].cost, other[3].cost
    assert cost == pytest.approx(cost_ref, rel=1e-5)
    np.testing.assert_allclose(other[0].vector, reference[0].vector, rtol=2e-4, atol=1e-5)


def test_numeric_jacobian_needs_trf():
    obj, img, start, sim = _small_problem()
    with pytest.raises(ValueError, match="needs solver='trf'"):
        bundle_adjust(
            obj, img, start, sim.rvecs, sim.tvecs, free_intrinsics_mask(4), jacobian="numeric"
        )
    with pytest.raises(ValueError, match="solver must be one of"):
        bundle_adjust(obj, img, start, sim.rvecs, sim.tvecs, free_intrinsics_mask(4), solver="bfgs")


def test_covariance_is_none_when_underdetermined():
    board = board_points((2, 2), 0.1)[:1]  # one point per view
    obj = [board, board + 0.05, board - 0.05]
    rvecs = np.zeros((3, 3))
    tvecs = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0], [0.0, 0.3, 1.0]])
    img = [
        project_points(IR_CAMERA, o @ rodrigues(r).T + t)[0]
        for o, r, t in zip(obj, rvecs, tvecs, strict=True)
    ]
    problem, x0 = _make_problem(obj, img, IR_CAMERA, rvecs, tvecs, free_intrinsics_mask(4))
    assert intrinsic_covariance(problem, x0) is None


def test_free_mask_validates_terms():
    assert free_intrinsics_mask(4).sum() == 9 and free_intrinsics_mask(5).sum() == 10
    with pytest.raises(ValueError, match="4 or 5"):
        free_intrinsics_mask(3)
