"""Scores that rank calibration methods: the dissertation's (eq. 12-14) and the kit's own.

The dissertation's scores (``../shared/thesis/dissertation.txt`` lines ~2670-2760, listings A.3,
A.5, A.6), as its listings compute them:

- **RCA** (eq. 13), "ratio of calibrated to actual": per board ``i`` the mean of its observed
  corners (``gridInfo.x_mean``) and the mean of the same corners reprojected by the calibration
  (``paramEst.y_mean``, A.5) are expressed in the pixel polar coordinates of ``Spherical_s.m``
  (A.3, :func:`calibration.spherical.pixel_polar`) around the principal point; ``RR_i`` is the
  ratio of calibrated to measured radius, ``RA_i`` that of the bearings (degrees)::

      RR = mean_i r_cal_i / r_meas_i,   RA = mean_i theta_cal_i / theta_meas_i,
      RCA = (RR + RA) / 2,              score |RCA - 1|

  (the mean over boards of ``(RR_i + RA_i) / 2`` is the same number). A ratio of bearings is not
  invariant to where the bearing starts: a board near bearing 0 seen at 359 deg gives RA ~ 359.
  That is the thesis's definition; :func:`rca_ratios` refuses boards at bearing 0 instead of
  dividing by it.
- **eps_d** (eq. 14), the reprojection error: the mean over all points of the Euclidean distance
  between observed and reprojected pixel (``avg_er = mean(sqrt(ex^2 + ey^2))`` of A.6). Not the
  RMS the kit reports as ``rms`` (``sqrt(mean(ex^2 + ey^2))``, always >= eps_d).
- **f** (eq. 12), the fitness ranked in Table 19: ``sqrt(|RCA - 1|^2 + eps_d^2 + t^2)``,
  unweighted, with ``t`` the calibration time in seconds.

The kit's own scores, kept because they answer a question the thesis's do not (how far the
estimated board positions are from positions measured on the bench):

- :func:`relative_distance_errors` / :func:`mean_relative_distance_error`: per board
  ``|p_est - p_meas| / |p_meas|`` of the board centres in the camera frame, and their mean;
- :func:`weighted_fitness`: a weighted mean of (mean relative distance error, reprojection error,
  time), each divided by a scale; :func:`pareto_front` lists the non-dominated runs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calibration.spherical import pixel_polar

__all__ = [
    "board_mean_points",
    "rca_ratios",
    "rca",
    "rca_score",
    "eps_d",
    "fitness_f",
    "relative_distance_errors",
    "mean_relative_distance_error",
    "weighted_fitness",
    "pareto_front",
]


# --------------------------------------------------------------------------------------------
# the dissertation's scores (eq. 12-14)


def _pixels(name: str, value, *, min_rows: int = 1) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < min_rows:
        raise ValueError(f"{name} must have shape (N, 2) with N >= {min_rows}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinity; remove those points first")
    return arr


def board_mean_points(points_per_board: Sequence[np.ndarray]) -> np.ndarray:
    """(V, 2) mean pixel of each board's points (``gridInfo.x_mean`` / ``paramEst.y_mean``).

    Parameters
    ----------
    points_per_board : V arrays of shape (N_i, 2), pixels

    Returns
    -------
    (V, 2) float64 ndarray, pixels

    Raises
    ------
    ValueError
        No board, a board without points, or NaN / infinity.

    Examples
    --------
    >>> board_mean_points([[[0.0, 0.0], [2.0, 4.0]]]).tolist()
    [[1.0, 2.0]]
    """
    if len(points_per_board) == 0:
        raise ValueError("points_per_board is empty; give one (N_i, 2) array per board")
    return np.stack([_pixels(f"board {i}", p).mean(axis=0) for i, p in enumerate(points_per_board)])


def rca_ratios(
    calibrated: np.ndarray, measured: np.ndarray, center: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """Per-board ratios ``RR_i`` (radius) and ``RA_i`` (bearing) of eq. 13.

    Parameters
    ----------
    calibrated : (V, 2) array_like, reprojected board mean points, pixels
    measured : (V, 2) array_like, observed board mean points, pixels
    center : (cx, cy), the principal point, pixels (``gen_KK_est(1:2, 3)`` of A.3)

    Returns
    -------
    rr, ra : (V,) float64 ndarrays, dimensionless (1 = perfect)

    Raises
    ------
    ValueError
        Shapes differ, NaN / infinity, or a measured point at the centre (radius 0) or at
        bearing 0 (straight up in the image), where the ratio is undefined.

    Examples
    --------
    >>> rr, ra = rca_ratios([[110.0, 0.0]], [[100.0, 0.0]], (0.0, 0.0))
    >>> float(rr[0]), float(ra[0])
    (1.1, 1.0)
    """
    cal = _pixels("calibrated", calibrated)
    meas = _pixels("measured", measured)
    if cal.shape != meas.shape:
        raise ValueError(
            f"calibrated {cal.shape} and measured {meas.shape} differ in shape; give one point "
            "per board, in the same order"
        )
    r_cal, theta_cal, _ = pixel_polar(cal, center)
    r_meas, theta_meas, _ = pixel_polar(meas, center)
    bad = np.flatnonzero((r_meas == 0) | (theta_meas == 0))
    if bad.size:
        raise ValueError(
            f"measured board points {bad.tolist()} lie at the centre or at bearing 0, where the "
            "thesis's ratios (eq. 13) divide by zero; leave those boards out"
        )
    return r_cal / r_meas, theta_cal / theta_meas


def rca(calibrated: np.ndarray, measured: np.ndarray, center: Sequence[float]) -> float:
    """RCA of eq. 13: ``(RR + RA) / 2`` with ``RR``, ``RA`` the board means of :func:`rca_ratios`.

    Parameters
    ----------
    calibrated, measured, center : see :func:`rca_ratios`

    Returns
    -------
    float, dimensionless (1 = perfect)

    Raises
    ------
    ValueError
        See :func:`rca_ratios`.

    Examples
    --------
    >>> rca([[110.0, 0.0], [0.0, 100.0]], [[100.0, 0.0], [0.0, 100.0]], (0.0, 0.0))
    1.025
    """
    rr, ra = rca_ratios(calibrated, measured, center)
    return float((np.mean(rr) + np.mean(ra)) / 2.0)


def rca_score(rca_value: float) -> float:
    """The evaluation criterion of RCA, ``|RCA - 1|`` (thesis text after eq. 13).

    Examples
    --------
    >>> round(rca_score(0.975), 6)
    0.025
    """
    value = float(rca_value)
    if not np.isfinite(value):
        raise ValueError(f"rca_value must be finite, got {rca_value!r}")
    return abs(value - 1.0)


def eps_d(residuals: Sequence[np.ndarray] | np.ndarray) -> float:
    """Reprojection error of eq. 14: mean Euclidean length of the point residuals (A.6).

    Parameters
    ----------
    residuals : (N, 2) array_like or a sequence of (N_i, 2) arrays, reprojected minus observed
        pixels

    Returns
    -------
    float, pixels

    Raises
    ------
    ValueError
        No residual, a wrong shape, or NaN / infinity (a point the model could not image).

    Examples
    --------
    >>> eps_d([[3.0, 4.0], [0.0, 1.0]])
    3.0
    """
    parts = [residuals] if isinstance(residuals, np.ndarray) else list(residuals)
    if parts and np.ndim(parts[0]) == 1:  # one (N, 2) list of pairs, not a list of boards
        parts = [np.asarray(parts, dtype=np.float64)]
    if not parts:
        raise ValueError("residuals is empty; give (N, 2) pixels or one (N_i, 2) array per board")
    stacked = np.concatenate(
        [
            _pixels(f"residuals[{i}]", np.reshape(r, (-1, 2)), min_rows=0)
            for i, r in enumerate(parts)
        ]
    )
    if stacked.size == 0:
        raise ValueError("residuals hold no point")
    return float(np.mean(np.hypot(stacked[:, 0], stacked[:, 1])))


def fitness_f(rca_score_value: float, eps_d_px: float, t_s: float) -> float:
    """Fitness of eq. 12, ``sqrt(|RCA - 1|^2 + eps_d^2 + t^2)``, unweighted (lower is better).

    Parameters
    ----------
    rca_score_value : ``|RCA - 1|`` (:func:`rca_score`), dimensionless, >= 0
    eps_d_px : reprojection error (:func:`eps_d`), pixels, >= 0
    t_s : calibration time, seconds, >= 0

    Returns
    -------
    float (the three terms are added as numbers, whatever their units, as the thesis does)

    Raises
    ------
    ValueError
        A term is negative, NaN or infinite.

    Examples
    --------
    >>> fitness_f(0.0, 3.0, 4.0)
    5.0
    """
    terms = np.array([rca_score_value, eps_d_px, t_s], dtype=np.float64)
    if not np.all(np.isfinite(terms)) or np.any(terms < 0):
        raise ValueError(f"|RCA - 1|, eps_d and t must be finite and >= 0, got {terms.tolist()}")
    return float(np.sqrt(np.sum(terms**2)))


# --------------------------------------------------------------------------------------------
# the kit's scores (board positions measured on the bench)


def _positions(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"{name} must have shape (N, 3) with N >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinity")
    return arr


def relative_distance_errors(estimated: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Per-board relative distance error ``|p_est_i - p_meas_i| / |p_meas_i|``.

    Parameters
    ----------
    estimated : (N, 3) array_like, estimated board positions, camera frame
    measured : (N, 3) array_like, measured positions of the same boards, same frame and unit

    Returns
    -------
    errors : (N,) float64 ndarray, dimensionless

    Raises
    ------
    ValueError
        On a shape mismatch, NaN/infinity, or a measured position at the origin (its relative
        error is undefined).

    Examples
    --------
    >>> relative_distance_errors([[1.1, 0, 0]], [[1.0, 0, 0]]).round(6)
    array([0.1])
    """
    est = _positions("estimated", estimated)
    meas = _positions("measured", measured)
    if est.shape != meas.shape:
        raise ValueError(
            f"estimated {est.shape} and measured {meas.shape} positions differ in shape; "
            "give one measured position per estimated board, in the same order"
        )
    distance = np.linalg.norm(meas, axis=1)
    at_origin = np.flatnonzero(distance == 0)
    if at_origin.size:
        raise ValueError(
            f"measured positions {at_origin.tolist()} are at the origin; a relative error "
            "needs a non-zero measured distance"
        )
    return np.linalg.norm(est - meas, axis=1) / distance


def mean_relative_distance_error(estimated: np.ndarray, measured: np.ndarray) -> float:
    """Mean of :func:`relative_distance_errors`, dimensionless (lower is better; x100 for %).

    The kit's board-position score (not the thesis's RCA, which compares pixel polar
    coordinates, see :func:`rca`).

    Parameters
    ----------
    estimated, measured : (N, 3) array_like, see ``relative_distance_errors``

    Returns
    -------
    float

    Raises
    ------
    ValueError
        See ``relative_distance_errors``.
    """
    return float(np.mean(relative_distance_errors(estimated, measured)))


def weighted_fitness(
    distance_error: float,
    eps: float,
    t: float,
    *,
    weights: Sequence[float] = (1.0, 1.0, 1.0),
    scales: Sequence[float] = (0.01, 1.0, 1.0),
) -> float:
    """The kit's weighted fitness of (distance error, reprojection error, time).

    Not the thesis's f (eq. 12, :func:`fitness_f`): each objective is divided by a scale that
    makes it dimensionless and the mean is weighted. Defaults: equal weights and scales
    ``(0.01, 1.0, 1.0)``, i.e. 1 % of relative distance error, 1 px and 1 s count the same.

    Parameters
    ----------
    distance_error : :func:`mean_relative_distance_error`, dimensionless, >= 0
    eps : reprojection error, pixels, >= 0 (prefer the held-out RMS)
    t : calibration time, seconds, >= 0
    weights : (w1, w2, w3) >= 0, not all 0
    scales : (s1, s2, s3) > 0, the values of the three objectives that count as one unit

    Returns
    -------
    float, ``(w1 d/s1 + w2 eps/s2 + w3 t/s3) / (w1 + w2 + w3)``, lower is better

    Raises
    ------
    ValueError
        On a negative or non-finite objective, a negative or all-zero weight, or a scale <= 0.

    Examples
    --------
    >>> weighted_fitness(0.02, 0.5, 0.5)
    1.0
    """
    objectives = np.array([distance_error, eps, t], dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    s = np.asarray(scales, dtype=np.float64)
    if w.shape != (3,) or s.shape != (3,):
        raise ValueError(f"weights and scales need 3 values each, got {w.shape} and {s.shape}")
    if not np.all(np.isfinite(objectives)) or np.any(objectives < 0):
        raise ValueError(
            f"distance_error, eps and t must be finite and >= 0, got {objectives.tolist()}"
        )
    if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() == 0:
        raise ValueError(f"weights must be >= 0 and not all 0, got {w.tolist()}")
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"scales must be > 0, got {s.tolist()}")
    return float(np.sum(w * objectives / s) / w.sum())


def pareto_front(objectives: np.ndarray) -> np.ndarray:
    """Rows not dominated by any other (every objective minimised).

    Row ``a`` dominates row ``b`` when ``a <= b`` in every column and ``a < b`` in one.

    Parameters
    ----------
    objectives : (M, K) array_like, e.g. columns (|RCA - 1|, eps_d, t) of M calibration runs

    Returns
    -------
    on_front : (M,) bool ndarray

    Raises
    ------
    ValueError
        When ``objectives`` is not 2-D or holds NaN.

    Examples
    --------
    >>> pareto_front([[1, 2], [2, 1], [2, 2]]).tolist()
    [True, True, False]
    """
    arr = np.asarray(objectives, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"objectives must be (M, K), got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise ValueError("objectives contain NaN")
    no_worse = np.all(arr[:, None, :] <= arr[None, :, :], axis=2)  # [a, b]: a <= b everywhere
    better = np.any(arr[:, None, :] < arr[None, :, :], axis=2)
    dominated = np.any(no_worse & better, axis=0)
    return ~dominated
