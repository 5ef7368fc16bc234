"""One entry point per calibration method: fit, held-out error, calib.json dictionary.

``calibrate(corners, method)`` runs ``mei``, ``dsc``, ``dsc4``, ``scaramuzza`` or ``generic``
(the thesis's BL3, :mod:`calibration.generic`) and returns the calib.json dictionary
(:mod:`calibration.result`) plus the per-corner data the plots need. ``generic`` and
``scaramuzza`` report a held-out error of their own model; for the Mei-model methods it adds ``refit_rms`` (intrinsics from all views, every pose refitted on
all corners) and ``holdout_rms`` (k-fold over views, see :mod:`calibration.holdout`), so a method's
own residual is never the only figure reported.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibration.bundle_adjustment import fit_poses, rms_of
from calibration.corner_set import CornerSet, subset
from calibration.cross_check import split_half_cross_check
from calibration.dsc import calibrate_dsc, calibrate_dsc4, outer_corners
from calibration.holdout import holdout_rms
from calibration.mei import rodrigues
from calibration.mei_calibration import MeiFit, calibrate_mei
from calibration.outliers import OUTLIER_FACTOR, outlier_report, reject_corner_outliers
from calibration.result import UNDERDETERMINED_NOTE, mei_result, unwrap_block
from calibration.uncertainty import ProjectionUncertainty, fit_uncertainty

METHODS = ("mei", "dsc", "dsc4", "scaramuzza", "generic")


@dataclass
class Diagnostics:
    """Per-board data for the plots (all views of the CornerSet that the fit used).

    Attributes
    ----------
    names : board names
    residuals : per board (N_i, 2) errors of ALL its corners, poses refitted (None: unknown)
    image_points : per board (N_i, 2) pixels
    center : principal point or model centre (pixels)
    per_board_rms, holdout_per_board_rms : (V,) pixels
    board_centres : (V, 3) board centres in the camera frame (board units), poses refitted on
        all corners with the method's intrinsics
    method_board_centres : (V, 3) the same from the method's own poses (dsc: from one point per
        board, so only loosely determined), or None
    projection_uncertainty : the 3-sigma projection-uncertainty map (``mei``), or None
    corner_residuals, corner_points : per board (N_i, 2) residuals and observed pixels of all
        corners under the method's own model, where ``residuals`` is None (``scaramuzza``: the
        plots do not draw them); used by :func:`add_thesis_scores`
    """

    names: list[str]
    residuals: list[np.ndarray] | None
    image_points: list[np.ndarray] | None
    center: tuple[float, float]
    per_board_rms: np.ndarray
    holdout_per_board_rms: np.ndarray | None
    board_centres: np.ndarray | None
    method_board_centres: np.ndarray | None = None
    projection_uncertainty: ProjectionUncertainty | None = None
    corner_residuals: list[np.ndarray] | None = None
    corner_points: list[np.ndarray] | None = None


def fit_mei_method(
    corners: CornerSet,
    method: str,
    *,
    distortion_terms: int = 4,
    centre_rule: str = "mean",
    solver: str = "schur",
) -> MeiFit:
    """Fit one of the Mei-model methods (``mei``, ``dsc``, ``dsc4``) on all views of ``corners``."""
    if method == "mei":
        return calibrate_mei(corners, distortion_terms=distortion_terms, solver=solver)
    if method == "dsc4":
        return calibrate_dsc4(corners, distortion_terms=distortion_terms, solver=solver)
    if method == "dsc":
        return calibrate_dsc(
            corners, centre=centre_rule, distortion_terms=distortion_terms, solver=solver
        )
    raise ValueError(f"unknown Mei-model method {method!r}; expected mei, dsc or dsc4")


def board_centre_in_board(object_points: np.ndarray) -> np.ndarray:
    """(3,) centre of a board view: mean of its four outer corners (mean of all points if absent)."""
    found = outer_corners(object_points, object_points[:, :2])
    return (found[0] if found is not None else np.asarray(object_points)).mean(axis=0)


def board_centres_in_camera(
    object_points: list[np.ndarray], rvecs: np.ndarray, tvecs: np.ndarray
) -> np.ndarray:
    """(V, 3) board centres in the camera frame: ``R c + t`` per view."""
    centres = np.stack([board_centre_in_board(np.asarray(o, dtype=float)) for o in object_points])
    R = rodrigues(np.asarray(rvecs, dtype=np.float64))
    return np.einsum("vij,vj->vi", R, centres) + np.asarray(tvecs, dtype=np.float64)


def calibrate(
    corners: CornerSet,
    method: str,
    *,
    distortion_terms: int = 4,
    centre_rule: str = "mean",
    solver: str = "schur",
    holdout_folds: int = 5,
    seed: int = 0,
    poly_degree: int = 4,
    reject_outliers: bool = False,
    cross_check_splits: int = 0,
) -> tuple[dict, Diagnostics]:
    """Run a method and measure it honestly.

    Parameters
    ----------
    corners : validated corners (all corners of every view)
    method : one of :data:`METHODS`
    distortion_terms : 4 or 5 (Mei-model methods)
    centre_rule : ``dsc``'s board-centre estimate, ``"mean"`` or ``"diagonals"``
    solver : bundle-adjustment solver (see :mod:`calibration.bundle_adjustment`)
    holdout_folds : k of the k-fold held-out error (0 skips it)
    seed : shuffling of the views into folds
    poly_degree : polynomial degree of ``scaramuzza``
    reject_outliers : ``mei``: remove corner outliers (:mod:`calibration.outliers`) and refit
        before anything else; without it they are only flagged
    cross_check_splits : ``mei``: run the split-half cross-check (:mod:`calibration.cross_check`)
        over this many random splits of the used views (0: skip)

    Returns
    -------
    result : the calib.json dictionary
    diagnostics : data for :func:`calibration.plots.plot_calibration`

    Raises
    ------
    ValueError
        an unknown ``method``, a fit that fails (see the method's function) or does not
        converge (the message names its worst views), outlier rejection or a cross-check asked
        of a method other than ``mei``.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if (reject_outliers or cross_check_splits) and method != "mei":
        raise ValueError(
            f"outlier rejection and the cross-check need the full-grid fit (--method mei), not "
            f"{method!r}"
        )

    def fit_this(c: CornerSet) -> MeiFit:
        return fit_mei_method(
            c, method, distortion_terms=distortion_terms, centre_rule=centre_rule, solver=solver
        )

    rejection = None
    if reject_outliers:
        rejection = reject_corner_outliers(corners, fit_this)
        corners = rejection.corners
    if method == "scaramuzza":
        return _scaramuzza(corners, poly_degree=poly_degree, holdout_folds=holdout_folds)
    if method == "generic":
        return _generic(corners, holdout_folds=holdout_folds, seed=seed)

    started = time.perf_counter()
    fit = fit_this(corners)
    seconds = time.perf_counter() - started
    if not fit.converged:
        worst = np.argsort(fit.per_view_rms)[::-1][:3]
        raise ValueError(
            f"{method} calibration did not converge ({fit.message}); views with the largest "
            "errors: "
            + ", ".join(
                f"{corners.names[fit.views_used[k]]} ({fit.per_view_rms[k]:.2f} px)" for k in worst
            )
            + ". Check those views' corners (order, board size) or remove them."
        )
    used = [corners.names[i] for i in fit.views_used]
    used_corners = subset(corners, fit.views_used)
    rvecs, tvecs, refit_residuals = fit_poses(
        used_corners.object_points, used_corners.image_points, fit.camera
    )
    refit = (rms_of(refit_residuals), np.array([rms_of([r]) for r in refit_residuals]))
    holdout, notes = _holdout_and_notes(
        used_corners, lambda train: fit_this(train).camera, holdout_folds, seed
    )
    if method in ("dsc", "dsc4"):
        notes.append(
            f"{method} fits {'one centre point' if method == 'dsc' else 'the four outer corners'} "
            "per board; rms is on those points, refit_rms and holdout_rms on all corners"
        )
    # the fit's views_used index into `corners`; mei_result names them from there
    result = mei_result(
        method,
        fit,
        corners,
        holdout=holdout,
        refit=refit,
        seconds=seconds,
        distortion_terms=distortion_terms,
        notes=notes,
    )
    if method == "dsc":
        result["centre_rule"] = centre_rule
    result["solver"] = solver
    projection = None
    if method == "mei":
        projection = _add_mei_uncertainty(
            result, fit, corners, rejection, fit_this, cross_check_splits, seed
        )
    K = fit.camera.K
    diagnostics = Diagnostics(
        names=used,
        residuals=refit_residuals,
        image_points=used_corners.image_points,
        center=(K[0, 2], K[1, 2]),
        per_board_rms=refit[1],
        holdout_per_board_rms=None if holdout is None else holdout.per_view_rms,
        board_centres=board_centres_in_camera(used_corners.object_points, rvecs, tvecs),
        method_board_centres=board_centres_in_camera(
            used_corners.object_points, fit.rvecs, fit.tvecs
        ),
        projection_uncertainty=projection,
    )
    return result, diagnostics


def _holdout_and_notes(
    used_corners: CornerSet, fit_intrinsics, holdout_folds: int, seed: int, **kw
):
    """(HoldoutResult or None, notes): the k-fold held-out error when at least 4 views allow it."""
    notes = []
    holdout = None
    if holdout_folds and used_corners.n_views >= 4:
        holdout = holdout_rms(used_corners, fit_intrinsics, folds=holdout_folds, seed=seed, **kw)
        if holdout.failures:
            notes.append(f"{len(holdout.failures)} hold-out fold(s) failed: {holdout.failures}")
    elif holdout_folds:
        notes.append(f"holdout skipped: {used_corners.n_views} views, at least 4 needed")
    else:
        notes.append("holdout skipped (holdout_folds=0)")
    return holdout, notes


def _add_mei_uncertainty(
    result: dict,
    fit: MeiFit,
    corners: CornerSet,
    rejection,
    fit_this,
    cross_check_splits: int,
    seed: int,
) -> ProjectionUncertainty | None:
    """Add ``outliers``, ``uncertainty`` and (when asked) ``cross_check`` to a mei result."""
    report = outlier_report(fit, corners)
    result["outliers"] = {
        "rule": f"corner residual > {OUTLIER_FACTOR:g} x the median corner residual",
        "threshold_px": report.threshold_px,
        "flagged": report.flagged,
        "rejected": None if rejection is None else rejection.rejected,
        "rejection_rounds": None if rejection is None else rejection.rounds,
    }
    if report.flagged:
        result["notes"].append(
            f"{len(report.flagged)} corner(s) flagged as outliers (see outliers.flagged; the "
            "uncertainty includes them): --reject-outliers removes them and refits"
        )
    try:
        uncertainty = fit_uncertainty(fit, corners)
    except ValueError as error:
        result["uncertainty"] = None
        result["notes"].append(f"no uncertainty: {error}")
        return None
    result["uncertainty"] = uncertainty.to_json()
    if cross_check_splits:

        def quantities(half: CornerSet) -> dict[str, tuple[float, float]]:
            half_fit = reject_corner_outliers(half, fit_this).fit if rejection else fit_this(half)
            if not half_fit.converged:
                raise ValueError(f"the fit did not converge ({half_fit.message})")
            return fit_uncertainty(half_fit, half, with_projection=False).derived

        used = subset(corners, fit.views_used)
        check = split_half_cross_check(used, quantities, splits=cross_check_splits, seed=seed)
        result["cross_check"] = check.to_json()
    return uncertainty.projection


def _scaramuzza(corners: CornerSet, *, poly_degree: int, holdout_folds: int):
    from calibration.scaramuzza import calibrate_scaramuzza

    result = calibrate_scaramuzza(corners, poly_degree=poly_degree, holdout_folds=holdout_folds)
    names = list(result.get("view_names") or corners.names)
    by_name = {n: i for i, n in enumerate(corners.names)}
    obj = [corners.object_points[by_name[n]] for n in names]
    centres = None
    if result.get("rvecs") is not None and result.get("tvecs") is not None:
        centres = board_centres_in_camera(obj, np.array(result["rvecs"]), np.array(result["tvecs"]))
    holdout = result.get("holdout_per_view_rms")
    center = tuple((result.get("scaramuzza") or {}).get("center") or result["unwrap"]["center"])
    corner_residuals = None
    if centres is not None and result.get("scaramuzza") is not None:
        from calibration.scaramuzza import project

        R = rodrigues(np.array(result["rvecs"]))
        t = np.array(result["tvecs"])
        corner_residuals = [
            project(np.asarray(o) @ R[k].T + t[k], result["scaramuzza"])
            - np.asarray(corners.image_points[by_name[n]])
            for k, (o, n) in enumerate(zip(obj, names, strict=True))
        ]
    diagnostics = Diagnostics(
        names=names,
        residuals=None,
        image_points=None,
        center=center,
        per_board_rms=np.asarray(result["per_view_rms"], dtype=float),
        holdout_per_board_rms=None
        if holdout is None
        else np.array([np.nan if v is None else v for v in holdout], dtype=float),
        board_centres=centres,
        corner_residuals=corner_residuals,
        corner_points=None
        if corner_residuals is None
        else [np.asarray(corners.image_points[by_name[n]]) for n in names],
    )
    return result, diagnostics


def _generic(corners: CornerSet, *, holdout_folds: int, seed: int):
    """The thesis's BL3 (:mod:`calibration.generic`): fit, held-out error, calib.json."""
    from calibration.generic import GenericCamera, calibrate_generic, fit_generic_poses

    fit = calibrate_generic(corners)
    used_corners = subset(corners, fit.views_used)
    notes = [
        "generic (BL3): Kannala-Brandt central model with Fourier-series distortion terms; "
        "K, xi and D are null (not the Mei model), its intrinsics are in 'generic'"
    ]

    def fit_intrinsics(train: CornerSet) -> GenericCamera:
        return calibrate_generic(train).camera

    holdout, holdout_notes = _holdout_and_notes(
        used_corners, fit_intrinsics, holdout_folds, seed, refit_poses=fit_generic_poses
    )
    notes += holdout_notes
    used = [corners.names[i] for i in fit.views_used]
    underdetermined = fit.n_unknowns > fit.n_residuals
    if underdetermined:
        notes.insert(0, UNDERDETERMINED_NOTE)
    result = {
        "method": "generic",
        "rms": fit.rms,
        "holdout_rms": None if holdout is None else holdout.rms,
        "K": None,
        "xi": None,
        "D": None,
        "generic": fit.camera.to_dict(),
        "image_size": [int(corners.image_size[0]), int(corners.image_size[1])],
        "views_used": len(fit.views_used),
        "view_names": used,
        "views_deactivated": [
            {"name": d["name"], "reason": d["reason"]}
            for d in corners.dropped + fit.views_deactivated
        ],
        "seconds": fit.seconds,
        "underdetermined": underdetermined,
        "n_residuals": fit.n_residuals,
        "n_unknowns": fit.n_unknowns,
        "converged": fit.converged,
        "message": fit.message,
        "per_view_rms": fit.per_view_rms.tolist(),
        "holdout_per_view_rms": None if holdout is None else holdout.per_view_rms.tolist(),
        "holdout_folds": None
        if holdout is None
        else [[used[i] for i in fold] for fold in holdout.folds],
        "holdout_failures": None if holdout is None else holdout.failures,
        "rvecs": fit.rvecs.tolist(),
        "tvecs": fit.tvecs.tolist(),
        "unwrap": unwrap_block(fit.camera.center, corners),
        "notes": notes,
    }
    diagnostics = Diagnostics(
        names=used,
        residuals=fit.residuals,
        image_points=used_corners.image_points,
        center=fit.camera.center,
        per_board_rms=fit.per_view_rms,
        holdout_per_board_rms=None if holdout is None else holdout.per_view_rms,
        board_centres=board_centres_in_camera(used_corners.object_points, fit.rvecs, fit.tvecs),
    )
    return result, diagnostics


def read_board_positions(path: str | Path) -> dict[str, np.ndarray]:
    """Measured board-centre positions, camera frame, board units: JSON ``{"<view name>": [x, y, z]}``.

    Raises
    ------
    ValueError
        not a JSON object of 3-vectors.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: cannot read board positions ({error})") from None
    if not isinstance(data, dict) or not data:
        raise ValueError(
            f'{path}: expected a JSON object {{"<view name>": [x, y, z], ...}} of measured '
            "board-centre positions in the camera frame"
        )
    out = {}
    for name, value in data.items():
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(
                f"{path}: position of {name!r} must be 3 finite numbers, got {value!r}"
            )
        out[str(name)] = arr
    return out


def add_fitness(result: dict, diagnostics: Diagnostics, measured: dict[str, np.ndarray]) -> dict:
    """Add the kit's board-position scores for the boards with a measured position.

    ``board_distance_error`` (:func:`calibration.fitness.mean_relative_distance_error`) uses the
    board poses refitted on all corners with the method's intrinsics;
    ``board_distance_error_method_poses`` (Mei-model methods) the method's own poses.
    ``weighted_fitness`` (:func:`calibration.fitness.weighted_fitness`) combines it with the
    held-out RMS (the fitted RMS when no hold-out was possible) and the fit time. These are not
    the thesis's RCA and f (eq. 12-13): see :func:`add_thesis_scores`.
    """
    from calibration.fitness import mean_relative_distance_error, weighted_fitness

    if diagnostics.board_centres is None:
        raise ValueError(
            "this method's result has no board poses: the board distance error cannot be computed"
        )
    names = [n for n in diagnostics.names if n in measured]
    if not names:
        raise ValueError(
            f"no measured board position matches a used view; views: {diagnostics.names}, "
            f"measured: {sorted(measured)}"
        )
    index = {n: i for i, n in enumerate(diagnostics.names)}
    estimated = np.stack([diagnostics.board_centres[index[n]] for n in names])
    truth = np.stack([measured[n] for n in names])
    value = mean_relative_distance_error(estimated, truth)
    eps = result["holdout_rms"] if result.get("holdout_rms") is not None else result["rms"]
    result = dict(result)
    result["board_distance_error"] = value
    result["board_distance_views"] = names
    if diagnostics.method_board_centres is not None:
        own = np.stack([diagnostics.method_board_centres[index[n]] for n in names])
        result["board_distance_error_method_poses"] = mean_relative_distance_error(own, truth)
    result["weighted_fitness"] = weighted_fitness(value, float(eps), float(result["seconds"]))
    result["weighted_fitness_eps"] = (
        "holdout_rms" if result.get("holdout_rms") is not None else "rms"
    )
    return result


def add_thesis_scores(result: dict, diagnostics: Diagnostics) -> dict:
    """Add the thesis's RCA (eq. 13), eps_d (eq. 14) and f (eq. 12) as ``thesis_scores``.

    Measured points are the observed corners, calibrated points the same corners reprojected
    with the method's intrinsics and the poses refitted on all corners (the method's own
    residuals for ``scaramuzza`` and ``generic``, which fit all corners); the centre is the
    method's principal point; ``t`` is the fit time (``seconds``). The thesis computed eps_d on
    each method's own fitted points (DSC: one per board, hence its ~1e-5 px): here every method
    is scored on all corners, so the figures compare.

    Raises
    ------
    ValueError
        The result has no per-corner data (no residuals and no poses to reproject), or a board
        lies where eq. 13 divides by zero (see :func:`calibration.fitness.rca_ratios`).
    """
    from calibration.fitness import board_mean_points, eps_d, fitness_f, rca_ratios, rca_score

    residuals, observed = diagnostics.residuals, diagnostics.image_points
    if residuals is None:
        residuals, observed = diagnostics.corner_residuals, diagnostics.corner_points
    if residuals is None or observed is None:
        raise ValueError(
            f"{result['method']}: no per-corner residuals to compute the thesis scores from"
        )
    measured = board_mean_points(observed)
    calibrated = board_mean_points([o + r for o, r in zip(observed, residuals, strict=True)])
    rr, ra = rca_ratios(calibrated, measured, diagnostics.center)
    value = float((np.mean(rr) + np.mean(ra)) / 2.0)
    score = rca_score(value)
    error = eps_d(residuals)
    seconds = float(result["seconds"])
    result = dict(result)
    result["thesis_scores"] = {
        "rca": value,
        "rr": float(np.mean(rr)),
        "ra": float(np.mean(ra)),
        "rca_score": score,
        "rca_mean_abs_deviation": float(np.mean(np.abs((rr + ra) / 2.0 - 1.0))),
        "eps_d_px": error,
        "t_s": seconds,
        "f": fitness_f(score, error, seconds),
        "points": "all corners of the used views; poses refitted with the method's intrinsics",
    }
    return result
