"""Corner outliers: flagged before the noise is estimated, optionally rejected by refitting.

A corner is flagged when the length of its residual exceeds :data:`OUTLIER_FACTOR` times the
median residual length of all fitted corners. For Gaussian corner noise the length is Rayleigh
distributed (median ``1.18 sigma``), so the threshold sits at ``~5.9 sigma``, which a Gaussian
corner passes with probability ~3e-8: a flagged corner is a detection that missed, not noise.
The median is robust to the outliers themselves (a 12 px miss among 0.5 px corners does not
move it).

``reject_corner_outliers`` removes the flagged corners and refits, repeatedly, until no corner
is flagged; every removed corner is listed with its view, its index in the view as given and
its residual at the time it was removed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from calibration.corner_set import CornerSet
from calibration.mei_calibration import MeiFit

#: A corner whose residual exceeds this many times the median corner residual is an outlier.
OUTLIER_FACTOR = 5.0
#: Refits of ``reject_corner_outliers`` before it gives up.
MAX_REJECTION_ROUNDS = 10


@dataclass
class OutlierReport:
    """Attributes
    ----------
    threshold_px : residual length above which a corner is flagged, pixels
    flagged : one ``{"view", "corner", "residual_px"}`` per flagged corner (view name, index
        of the corner in the view as given, residual length in pixels), largest first
    """

    threshold_px: float
    flagged: list[dict] = field(default_factory=list)


@dataclass
class Rejection:
    """Result of :func:`reject_corner_outliers`.

    Attributes
    ----------
    corners : the views with the rejected corners removed (all views kept)
    fit : the fit on ``corners``, in which no corner is flagged
    rejected : every removed corner, ``{"view", "corner", "residual_px", "round"}``
    rounds : refits done after the first fit
    """

    corners: CornerSet
    fit: MeiFit
    rejected: list[dict]
    rounds: int


def flag_outliers(
    residuals: list[np.ndarray],
    view_names: list[str],
    corner_indices: list[np.ndarray] | None = None,
    *,
    factor: float = OUTLIER_FACTOR,
) -> OutlierReport:
    """Flag corners whose residual exceeds ``factor`` x the median residual length.

    Parameters
    ----------
    residuals : per view (N_i, 2) projected minus observed pixels of the fitted corners
    view_names : one name per view
    corner_indices : per view (N_i,) index of each corner in the view as first given (None:
        0..N_i-1)
    factor : see :data:`OUTLIER_FACTOR`

    Returns
    -------
    OutlierReport

    Raises
    ------
    ValueError
        lengths differ, ``factor`` is not positive, or no finite residual is given.
    """
    if len(residuals) != len(view_names):
        raise ValueError(f"{len(residuals)} residual arrays but {len(view_names)} view names")
    if not factor > 0:
        raise ValueError(f"factor must be positive, got {factor!r}")
    lengths = [np.hypot(*np.asarray(r, dtype=np.float64).reshape(-1, 2).T) for r in residuals]
    pooled = np.concatenate(lengths) if lengths else np.zeros(0)
    pooled = pooled[np.isfinite(pooled)]
    if pooled.size == 0:
        raise ValueError("no finite corner residual to judge outliers by")
    threshold = float(factor * np.median(pooled))
    flagged = []
    for v, (name, length) in enumerate(zip(view_names, lengths, strict=True)):
        index = np.arange(len(length)) if corner_indices is None else corner_indices[v]
        # a corner not imaged (NaN residual) is an outlier too
        for k in np.flatnonzero(~(length <= threshold)):
            flagged.append({"view": name, "corner": int(index[k]), "residual_px": float(length[k])})
    flagged.sort(key=lambda d: -d["residual_px"] if np.isfinite(d["residual_px"]) else -np.inf)
    return OutlierReport(threshold_px=threshold, flagged=flagged)


def outlier_report(fit: MeiFit, corners: CornerSet, **kwargs) -> OutlierReport:
    """:func:`flag_outliers` of a fit's residuals, naming the views of ``corners`` it used."""
    return flag_outliers(fit.residuals, [corners.names[i] for i in fit.views_used], **kwargs)


def reject_corner_outliers(
    corners: CornerSet,
    fit: Callable[[CornerSet], MeiFit],
    *,
    factor: float = OUTLIER_FACTOR,
    max_rounds: int = MAX_REJECTION_ROUNDS,
) -> Rejection:
    """Fit, remove the flagged corners, refit, until no corner is flagged.

    Parameters
    ----------
    corners : all views
    fit : the calibration (e.g. ``calibrate_mei``); its residuals cover the views it used
    factor : see :data:`OUTLIER_FACTOR`
    max_rounds : refits at most

    Returns
    -------
    Rejection

    Raises
    ------
    ValueError
        still flagging after ``max_rounds`` refits (the errors are not a few outliers: check the
        board size and corner order), or a fit fails.
    """
    indices = [np.arange(len(p)) for p in corners.image_points]
    current = corners
    rejected: list[dict] = []
    result = fit(current)
    for round_ in range(max_rounds + 1):
        used = result.views_used
        report = flag_outliers(
            result.residuals,
            [current.names[i] for i in used],
            [indices[i] for i in used],
            factor=factor,
        )
        if not report.flagged:
            return Rejection(current, result, rejected, round_)
        if round_ == max_rounds:
            break
        rejected += [dict(d, round=round_ + 1) for d in report.flagged]
        drop: dict[str, set[int]] = {}
        for d in report.flagged:
            drop.setdefault(d["view"], set()).add(d["corner"])
        keeps = [
            ~np.isin(indices[v], sorted(drop.get(name, ()))) for v, name in enumerate(current.names)
        ]
        indices = [ix[keep] for ix, keep in zip(indices, keeps, strict=True)]
        current = CornerSet(
            object_points=[o[k] for o, k in zip(current.object_points, keeps, strict=True)],
            image_points=[p[k] for p, k in zip(current.image_points, keeps, strict=True)],
            image_size=current.image_size,
            names=list(current.names),
            board_size=current.board_size,
            dropped=list(current.dropped),
        )
        result = fit(current)
    raise ValueError(
        f"outlier rejection still flags corners after {max_rounds} refits ({len(rejected)} "
        "removed): the errors are not a few missed corners; check the board size and the corner "
        "order of the worst views"
    )
