"""Full-grid calibration of the Mei unified model (the dissertation's Baseline 2, ``--method mei``).

1. Initialisation from the grids as ``cv::omnidir`` does (Li et al., IROS 2013, section III):
   principal point at the image centre, ``xi = 1``, no distortion; per view a linear estimate of
   the pose and of the generalised focal length ``gamma`` (Scaramuzza's equations for the
   parabolic case); the median ``gamma`` is kept. A view whose error with it reaches 100 px gets
   a second start (its pose from its rays under that camera) and is left out only if that fails
   too (``cv::omnidir`` leaves it out at once, its ``idx``).
2. Levenberg-Marquardt over all intrinsics and poses with the analytic Jacobian of
   :mod:`calibration.mei` (:func:`calibration.bundle_adjustment.bundle_adjust`). The Jacobian is
   block-sparse (each residual depends on the intrinsics and on its own view's 6 pose
   parameters): the default ``schur`` solver eliminates the pose blocks; ``lm`` is
   ``scipy.optimize.least_squares`` (MINPACK) with the same Jacobian, dense; ``trf`` uses it
   sparse, or finite differences grouped by ``jac_sparsity``
   (:func:`calibration.bundle_adjustment.jacobian_sparsity`). All reach cv2.omnidir's minimum.
3. Views whose error explodes are deactivated and the fit repeated (the ``check_cond`` step of Mei's
   ``go_omni_calib``): a view is dropped when its pose block is ill-conditioned, when some of its
   points fall behind the mirror, or when its RMS exceeds ``explode_factor`` times the median
   view RMS. Every dropped view is reported with its reason.

The same bundle adjuster serves ``dsc`` and ``dsc4`` (:mod:`calibration.dsc`) and the pose refits
of :mod:`calibration.holdout`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from calibration.bundle_adjustment import (
    _Problem,
    bundle_adjust,
    check_planar_board,
    fit_poses,
    free_intrinsics_mask,
    pose_conditioning,
    rms_of,
    uncertainties_3sigma,
    view_residuals,
)
from calibration.corner_set import CornerSet
from calibration.mei import INTRINSIC_NAMES, MeiCamera, rotation_to_rvec

#: Views whose error after the linear initialisation reaches this many pixels are left out
#: (the threshold of ``cv::omnidir::internal::initializeCalibration``).
INITIAL_ERROR_LIMIT_PX = 100.0


@dataclass
class MeiFit:
    """Result of a Mei-model fit (any method that estimates the Mei intrinsics).

    Attributes
    ----------
    camera : fitted intrinsics
    rvecs, tvecs : (V, 3) ndarray, board -> camera pose of each used view
    views_used : indices (into the input CornerSet) of the V views kept
    views_deactivated : one ``{"index", "name", "reason"}`` per view left out
    residuals : list of (N_i, 2) ndarray, projected minus observed pixels of the fitted points
    rms : sqrt(mean over fitted points of dx^2 + dy^2), pixels
    per_view_rms : (V,) ndarray, pixels
    free_parameters : names of the intrinsics that were estimated
    uncertainties_3sigma : name -> 3 sigma (``cv::omnidir`` convention), None when the normal
        matrix is singular (under-determined problems)
    n_residuals, n_unknowns : sizes of the least-squares problem
    converged : solver reported success
    message : solver message
    n_evaluations : residual evaluations used
    seconds : wall-clock time of the fit
    """

    camera: MeiCamera
    rvecs: np.ndarray
    tvecs: np.ndarray
    views_used: list[int]
    views_deactivated: list[dict] = field(default_factory=list)
    residuals: list[np.ndarray] = field(default_factory=list)
    rms: float = float("nan")
    per_view_rms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    free_parameters: list[str] = field(default_factory=list)
    uncertainties_3sigma: dict[str, float] | None = None
    n_residuals: int = 0
    n_unknowns: int = 0
    converged: bool = False
    message: str = ""
    n_evaluations: int = 0
    seconds: float = 0.0

    @property
    def underdetermined(self) -> bool:
        return self.n_unknowns > self.n_residuals


# --------------------------------------------------------------------------------------------
# initialisation (cv::omnidir)


def initialise_from_grids(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    image_size: tuple[int, int],
) -> tuple[MeiCamera, np.ndarray, np.ndarray, np.ndarray]:
    """Linear initialisation of ``cv::omnidir`` (parabolic model, principal point at the centre).

    Per view: the null vector of ``[-v X, -v Y, u X, u Y, -v, u]`` gives ``r11, r12, r21, r22, t1,
    t2`` up to scale; orthonormality gives ``r31, r32``; a linear system in Scaramuzza's form gives
    ``gamma`` and ``t3``. Of the four sign choices the one with the smallest error is kept.

    Returns
    -------
    camera : K = [[gamma, 0, w/2], [0, gamma, h/2], [0, 0, 1]] (median gamma), xi = 1, D = 0
    rvecs, tvecs : (V, 3) per-view initial poses
    initial_errors : (V,) mean reprojection error (pixels) of each view with the median gamma
    """
    u0, v0 = image_size[0] / 2.0, image_size[1] / 2.0
    n_views = len(image_points)
    rvecs = np.zeros((n_views, 3))
    tvecs = np.zeros((n_views, 3))
    gammas = np.full(n_views, np.nan)
    for i in range(n_views):
        obj = np.asarray(object_points[i], dtype=np.float64)
        img = np.asarray(image_points[i], dtype=np.float64)
        X, Y = obj[:, 0], obj[:, 1]
        u, v = img[:, 0] - u0, img[:, 1] - v0
        rho2 = u * u + v * v
        M = np.stack([-v * X, -v * Y, u * X, u * Y, -v, u], axis=1)
        null = np.linalg.svd(M)[2][-1]
        best = np.inf
        for sign in (1.0, -1.0):
            r11, r12, r21, r22, t1, t2 = null * sign
            b = r11 * r11 + r21 * r21 - r12 * r12 - r22 * r22
            c = -((r11 * r12 + r21 * r22) ** 2)
            r31_sq = (-b + np.sqrt(b * b - 4.0 * c)) / 2.0
            if not np.isfinite(r31_sq) or r31_sq <= 0:
                continue
            for sign2 in (1.0, -1.0):
                r31 = sign2 * np.sqrt(r31_sq)
                r32 = -(r11 * r12 + r21 * r22) / r31
                r1 = np.array([r11, r21, r31])
                r2 = np.array([r12, r22, r32])
                t = np.array([t1, t2, 0.0])
                scale = 1.0 / np.linalg.norm(r1)
                r1, r2, t = r1 * scale, r2 * scale, t * scale
                a_col = np.concatenate(
                    [(r1[1] * X + r2[1] * Y + t[1]) / 2.0, (r1[0] * X + r2[0] * Y + t[0]) / 2.0]
                )
                A = np.stack(
                    [a_col, -a_col * np.concatenate([rho2, rho2]), -np.concatenate([v, u])], axis=1
                )
                B = np.concatenate([v * (r1[2] * X + r2[2] * Y), u * (r1[2] * X + r2[2] * Y)])
                col_max = np.max(np.abs(A), axis=0)
                col_max[col_max == 0] = 1.0
                sol = np.linalg.lstsq(A / col_max, B, rcond=None)[0] / col_max
                if sol[1] == 0 or sol[0] / sol[1] <= 0:
                    continue
                gamma = np.sqrt(sol[0] / sol[1])
                t[2] = sol[2]
                R = np.stack([r1, r2, np.cross(r1, r2)], axis=1)
                rvec = rotation_to_rvec(R)
                cam = MeiCamera(np.array([[gamma, 0, u0], [0, gamma, v0], [0, 0, 1]]), 1.0)
                err = _mean_error(obj, img, rvec, t, cam)
                if err < best:
                    best = err
                    rvecs[i], tvecs[i], gammas[i] = rvec, t, gamma
    finite = np.sort(gammas[np.isfinite(gammas)])
    if finite.size == 0:
        raise ValueError(
            "initialisation failed: no view gave a usable focal-length estimate (are the image "
            "points an omnidirectional view of a planar board, and imageSize right?)"
        )
    gamma = finite[finite.size // 2]  # the upper median, as cv::omnidir's nth_element
    camera = MeiCamera(np.array([[gamma, 0, u0], [0, gamma, v0], [0, 0, 1]]), 1.0)
    errors = np.array(
        [
            _mean_error(object_points[i], image_points[i], rvecs[i], tvecs[i], camera)
            if np.isfinite(gammas[i])
            else np.inf
            for i in range(n_views)
        ]
    )
    return camera, rvecs, tvecs, errors


def _mean_error(obj, img, rvec, tvec, camera) -> float:
    return _mean_pixel_error(view_residuals([obj], [img], camera, rvec[None], tvec[None])[0])


def _mean_pixel_error(residuals: np.ndarray) -> float:
    """Mean length (pixels) of (N, 2) residuals; inf when a point is not imaged (NaN)."""
    err = np.hypot(residuals[:, 0], residuals[:, 1])
    return float(np.mean(err)) if np.all(np.isfinite(err)) else np.inf


# --------------------------------------------------------------------------------------------
# deactivation and uncertainties


def summarise_fit(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    camera: MeiCamera,
    rvecs: np.ndarray,
    tvecs: np.ndarray,
    free: np.ndarray,
    result,
    problem: _Problem,
    views_used: list[int],
    views_deactivated: list[dict],
    started: float,
) -> MeiFit:
    """Package a finished fit: residuals, RMS, 3-sigma uncertainties of the intrinsics."""
    residuals = view_residuals(object_points, image_points, camera, rvecs, tvecs)
    names = [n for n, f in zip(INTRINSIC_NAMES, free, strict=True) if f]
    unc = uncertainties_3sigma(problem, result.x, result.fun, names)
    return MeiFit(
        camera=camera,
        rvecs=rvecs,
        tvecs=tvecs,
        views_used=list(views_used),
        views_deactivated=list(views_deactivated),
        residuals=residuals,
        rms=rms_of(residuals),
        per_view_rms=np.array([rms_of([r]) for r in residuals]),
        free_parameters=names,
        uncertainties_3sigma=unc,
        n_residuals=int(result.fun.size),
        n_unknowns=int(result.x.size),
        converged=bool(result.success),
        message=str(result.message),
        n_evaluations=int(result.nfev),
        seconds=time.perf_counter() - started,
    )


def calibrate_mei(
    corners: CornerSet,
    *,
    distortion_terms: int = 4,
    fix_skew: bool = True,
    solver: str = "schur",
    jacobian: str = "analytic",
    explode_factor: float = 10.0,
    cond_limit: float = 1e8,
    initial_error_limit: float = INITIAL_ERROR_LIMIT_PX,
) -> MeiFit:
    """Full-grid Mei calibration (``--method mei``).

    Parameters
    ----------
    corners : all corners of every view (at least 3 views)
    distortion_terms : 4 (k1, k2, p1, p2: OpenCV's omnidir; A.2's est_dist = [1;1;1;1;0]) or 5
        (+ k3, which Mei's toolbox can estimate and A.2 does not)
    fix_skew : keep skew = 0 (``CALIB_FIX_SKEW``)
    solver, jacobian : see :func:`bundle_adjust`
    explode_factor : a view whose RMS exceeds this many times the median view RMS is deactivated
    cond_limit : a view whose pose normal matrix has a larger condition number is deactivated
    initial_error_limit : views with a larger initial mean error (pixels) are left out

    Returns
    -------
    MeiFit

    Raises
    ------
    ValueError
        fewer than 3 views remain, the object points are not a planar board (z = 0), no view
        gives a focal-length estimate in the initialisation, ``distortion_terms`` is not 4 or 5,
        or ``solver`` / ``jacobian`` is unknown.
    """
    started = time.perf_counter()
    free = free_intrinsics_mask(distortion_terms, fix_skew=fix_skew)
    check_planar_board(corners.object_points, corners.names)
    camera, rvecs, tvecs, init_errors = initialise_from_grids(
        corners.object_points, corners.image_points, corners.image_size
    )
    camera = MeiCamera(camera.K, camera.xi, np.zeros(distortion_terms))
    # a view whose own linear estimate failed gets a second chance: its pose from its rays
    # under the median-gamma camera (cv::omnidir would simply drop it)
    for i in np.flatnonzero(~(init_errors < initial_error_limit)):
        rv, tv, res = fit_poses([corners.object_points[i]], [corners.image_points[i]], camera)
        err = _mean_pixel_error(res[0])
        if err < initial_error_limit:
            rvecs[i], tvecs[i], init_errors[i] = rv[0], tv[0], err
    deactivated = [
        {
            "index": i,
            "name": corners.names[i],
            "reason": (
                f"initial mean reprojection error {init_errors[i]:.1f} px >= "
                f"{initial_error_limit:g} px"
                if np.isfinite(init_errors[i])
                else "the linear initialisation found no pose that images all its corners"
            ),
        }
        for i in range(corners.n_views)
        if not init_errors[i] < initial_error_limit
    ]
    used = [i for i in range(corners.n_views) if init_errors[i] < initial_error_limit]
    pose_of = {i: (rvecs[i], tvecs[i]) for i in used}
    while True:
        _require_views(used, corners, deactivated)
        obj = [corners.object_points[i] for i in used]
        img = [corners.image_points[i] for i in used]
        rv0 = np.array([pose_of[i][0] for i in used])
        tv0 = np.array([pose_of[i][1] for i in used])
        fitted, rv, tv, result, problem = bundle_adjust(
            obj, img, camera, rv0, tv0, free, solver=solver, jacobian=jacobian
        )
        residuals = view_residuals(obj, img, fitted, rv, tv)
        view_rms = np.array([rms_of([r]) for r in residuals])
        conds = pose_conditioning(problem, result.x)
        finite_rms = view_rms[np.isfinite(view_rms)]
        median = float(np.median(finite_rms)) if finite_rms.size else np.inf
        bad = []
        for k, i in enumerate(used):
            if not np.isfinite(view_rms[k]):
                reason = "some of its points fall behind the mirror with the fitted model"
            elif conds[k] > cond_limit:
                reason = f"pose normal matrix condition number {conds[k]:.2e} > {cond_limit:.0e}"
            elif view_rms[k] > explode_factor * median:
                reason = (
                    f"RMS {view_rms[k]:.2f} px > {explode_factor:g} x median view RMS "
                    f"{median:.2f} px"
                )
            else:
                continue
            bad.append(i)
            deactivated.append({"index": i, "name": corners.names[i], "reason": reason})
        if not bad:
            break
        # restart from the current estimate, without the exploded views
        pose_of = {i: (rv[k], tv[k]) for k, i in enumerate(used)}
        used = [i for i in used if i not in bad]
        camera = fitted
    return summarise_fit(
        obj, img, fitted, rv, tv, free, result, problem, used, deactivated, started
    )


def _require_views(used: list[int], corners: CornerSet, deactivated: list[dict]) -> None:
    if len(used) >= 3:
        return
    reasons = "; ".join(f"{d['name']}: {d['reason']}" for d in deactivated) or "none"
    raise ValueError(
        f"calibration needs at least 3 usable views, {len(used)} of {corners.n_views} remain "
        f"(deactivated: {reasons}). Add views of the board at other poses."
    )
