"""A fixed rig: one thermal -> visual transform from many frame pairs, robust to a few bad ones.

The cameras of a rig do not move against each other, so every pair's estimate
(:func:`preprocessing.registration.register_pair`) should be the same transform: their median is
robust to the pairs that fooled the estimator, and a pair far from it is suspect. NumPy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from preprocessing.planar_transforms import apply_matrix, fit_model, mean_corner_error
from preprocessing.registration import PairRegistration

DEFAULT_MAX_RIG_RESIDUAL_PX = 3.0


@dataclass(frozen=True)
class RigRegistration:
    """One transform for a fixed rig.

    Attributes
    ----------
    matrix : (3, 3) float64, thermal pixel -> visual pixel
    model : the pairs' model
    pairs : name -> each pair's own :class:`~preprocessing.registration.PairRegistration`
    rig_residuals_px : name -> mean corner distance (visual pixels) between the pair's estimate
        and ``matrix``
    refusals : name -> why that pair is not trusted (its own refusal, or too far from the rig's)
    """

    matrix: np.ndarray
    model: str
    pairs: dict[str, PairRegistration]
    rig_residuals_px: dict[str, float] = field(default_factory=dict)
    refusals: dict[str, str] = field(default_factory=dict)


def combine_registrations(
    pairs: dict[str, PairRegistration], *, max_rig_residual_px: float = DEFAULT_MAX_RIG_RESIDUAL_PX
) -> RigRegistration:
    """The rig's transform: the per-point median over the trustworthy pairs, fitted by the model.

    The points are a 3x3 grid over the thermal frame (corners, edge midpoints, centre); each
    trustworthy pair maps them, the median of the mapped positions is taken point by point, and
    the pairs' model is fitted to it (:func:`preprocessing.planar_transforms.fit_model`).

    Parameters
    ----------
    pairs : name -> :class:`~preprocessing.registration.PairRegistration`, one model and one pair
        of frame sizes
    max_rig_residual_px : a pair whose own estimate lies farther than this from the rig's
        (mean corner distance, visual pixels) is refused (a fixed rig does not move)

    Returns
    -------
    :class:`RigRegistration`; it is trustworthy only when ``refusals`` is empty.

    Raises
    ------
    ValueError
        No pairs, pairs of different models or frame sizes, or no trustworthy pair at all.
    """
    if not pairs:
        raise ValueError("combine_registrations needs at least one pair")
    first = next(iter(pairs.values()))
    geometry = (first.model, first.visual_shape, first.thermal_shape)
    for name, pair in pairs.items():
        if (pair.model, pair.visual_shape, pair.thermal_shape) != geometry:
            raise ValueError(
                f"pair {name!r} ({pair.model}, visual {pair.visual_shape}, thermal "
                f"{pair.thermal_shape}) differs from the others ({first.model}, visual "
                f"{first.visual_shape}, thermal {first.thermal_shape}); one rig has one geometry"
            )
    refusals = {name: pair.refusal for name, pair in pairs.items() if pair.refusal}
    good = [pair for name, pair in pairs.items() if name not in refusals]
    if not good:
        raise ValueError(
            f"no trustworthy pair among {len(pairs)}: "
            + "; ".join(f"{name}: {why}" for name, why in refusals.items())
        )
    height, width = first.thermal_shape
    grid = np.array(
        [[x, y] for y in (0, (height - 1) / 2, height - 1) for x in (0, (width - 1) / 2, width - 1)]
    )
    median = np.median(np.stack([apply_matrix(pair.matrix, grid) for pair in good]), axis=0)
    matrix = fit_model(grid, median, first.model)
    residuals = {
        name: mean_corner_error(pair.matrix, matrix, first.thermal_shape)
        for name, pair in pairs.items()
    }
    for name, residual in residuals.items():
        if name not in refusals and residual > max_rig_residual_px:
            refusals[name] = (
                f"its estimate lies {residual:.2f} px from the rig's > {max_rig_residual_px} px "
                "(a fixed rig does not move; register per frame if it does)"
            )
    return RigRegistration(matrix, first.model, dict(pairs), residuals, refusals)
