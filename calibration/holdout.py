"""Held-out accuracy: the number that compares calibration methods honestly.

A method's own residual measures how well it fits the points it was given; with few points per
view (``dsc``: 1, ``dsc4``: 4) that says little. ``holdout_rms`` leaves views out (k-fold over
views), fits the intrinsics on the remaining views with the method under test, then refits each
held-out view's pose on ALL its corners with those intrinsics fixed, and reports the RMS of those
corners. ``refit_rms`` is the in-sample variant: intrinsics from all views, every pose refitted on
all corners (the figure ``../shared/README.md`` quotes, e.g. 0.94 px for four-corner fits).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from calibration.bundle_adjustment import fit_poses, rms_of
from calibration.corner_set import CornerSet, subset
from calibration.mei import MeiCamera


@dataclass
class HoldoutResult:
    """Attributes
    ----------
    rms : sqrt(mean over all held-out corners of dx^2 + dy^2), pixels (NaN if no fold succeeded)
    per_view_rms : (n_views,) ndarray, pixels; NaN for views whose fold failed
    folds : the view indices held out in each fold
    failures : one ``{"fold", "views", "error"}`` per fold whose fit failed
    """

    rms: float
    per_view_rms: np.ndarray
    folds: list[list[int]]
    failures: list[dict] = field(default_factory=list)


def refit_rms(corners: CornerSet, camera: MeiCamera) -> tuple[float, np.ndarray]:
    """RMS of all corners of every view, intrinsics fixed to ``camera``, poses refitted.

    Returns
    -------
    rms : pixels
    per_view_rms : (n_views,) ndarray, pixels
    """
    _, _, residuals = fit_poses(corners.object_points, corners.image_points, camera)
    return rms_of(residuals), np.array([rms_of([r]) for r in residuals])


def fold_views(n_views: int, folds: int, seed: int = 0) -> list[list[int]]:
    """Split view indices into ``folds`` groups of near-equal size (shuffled with ``seed``)."""
    if folds < 2:
        raise ValueError(f"holdout needs at least 2 folds, got {folds}")
    folds = min(folds, n_views)
    order = np.random.default_rng(seed).permutation(n_views)
    return [sorted(int(i) for i in part) for part in np.array_split(order, folds)]


def holdout_rms(
    corners: CornerSet,
    fit_intrinsics: Callable[[CornerSet], MeiCamera],
    *,
    folds: int = 5,
    seed: int = 0,
    refit_poses: Callable | None = None,
) -> HoldoutResult:
    """k-fold held-out reprojection error of a calibration method.

    Parameters
    ----------
    corners : every view with ALL its corners (the refit uses them all, whatever the method fits)
    fit_intrinsics : the method under test: takes the training views, returns their intrinsics
    folds : number of folds (at most one per view); each view is held out exactly once
    seed : shuffling of the views into folds
    refit_poses : ``(object_points, image_points, camera) -> (rvecs, tvecs, residuals)`` for a
        camera that is not a :class:`MeiCamera` (e.g.
        :func:`calibration.generic.fit_generic_poses`); None: the Mei model's ``fit_poses``

    Returns
    -------
    HoldoutResult

    Raises
    ------
    ValueError
        fewer than 4 views (a fold would leave fewer than 3 to fit), or ``folds`` < 2.
    """
    if corners.n_views < 4:
        raise ValueError(
            f"holdout needs at least 4 views (3 to fit, 1 held out), got {corners.n_views}"
        )
    groups = fold_views(corners.n_views, folds, seed)
    per_view = np.full(corners.n_views, np.nan)
    held_residuals: list[np.ndarray] = []
    failures = []
    for k, held in enumerate(groups):
        train = [i for i in range(corners.n_views) if i not in held]
        try:
            camera = fit_intrinsics(subset(corners, train))
        except ValueError as error:
            failures.append(
                {"fold": k, "views": [corners.names[i] for i in held], "error": str(error)}
            )
            continue
        test = subset(corners, held)
        _, _, residuals = (refit_poses or fit_poses)(test.object_points, test.image_points, camera)
        for i, res in zip(held, residuals, strict=True):
            per_view[i] = rms_of([res])
            held_residuals.append(res)
    rms = rms_of(held_residuals) if held_residuals else float("nan")
    return HoldoutResult(rms=rms, per_view_rms=per_view, folds=groups, failures=failures)
