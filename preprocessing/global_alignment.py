"""A global start for registration: phase correlation over a small grid of rotations and scales.

ECC (:func:`cv2.findTransformECC`) converges from within a few pixels and degrees of the answer;
a rig's cameras can be tens of pixels and ~10 degrees apart. So, on coarse edge maps
(:mod:`preprocessing.edge_maps`), every candidate rotation and scale of the moving frame is tried,
:func:`cv2.phaseCorrelate` finds the shift for each, and the candidate whose edges correlate
best with the template's over their overlap wins.

Warps here map **template** pixel coordinates (column, row) to **moving** ones, as ECC's do:
``moving(W @ x) ~ template(x)``. NumPy/OpenCV only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

DEFAULT_ROTATIONS_DEG = tuple(float(angle) for angle in np.arange(-12.0, 12.01, 3.0))
DEFAULT_SCALES = (0.9, 1.0, 1.1)
"""The grid: +-12 degrees in 3 degree steps, scales 0.9-1.1 (ECC covers what lies between)."""


@dataclass(frozen=True)
class GlobalStart:
    """A candidate: ``warp`` (3, 3) template -> moving pixels, its edge correlation over the
    overlap, and the grid point it came from."""

    warp: np.ndarray
    correlation: float
    rotation_deg: float
    scale: float


def warp_to_template(moving: np.ndarray, warp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``moving`` resampled on the template's grid: ``out(x) = moving(warp @ x)``, 0 outside."""
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    size = (shape[1], shape[0])
    if np.allclose(warp[2], (0.0, 0.0, 1.0)):
        return cv2.warpAffine(moving, warp[:2], size, flags=flags, borderMode=cv2.BORDER_CONSTANT)
    return cv2.warpPerspective(moving, warp, size, flags=flags, borderMode=cv2.BORDER_CONSTANT)


def overlap_correlation(template: np.ndarray, moving: np.ndarray, warp: np.ndarray) -> float:
    """Pearson correlation of ``template`` and warped ``moving`` over the pixels both see.

    Returns 0.0 when the overlap is under a tenth of the template or either side is flat there.
    """
    warped = warp_to_template(moving, warp, template.shape)
    inside = warp_to_template(np.ones_like(moving), warp, template.shape) > 0.999
    count = int(np.count_nonzero(inside))
    if count < 0.1 * inside.size:
        return 0.0
    mask = inside.astype(np.uint8)
    # cv2 reductions, not NumPy dot products: no BLAS threads on a loaded machine
    mean_a, std_a = (value[0, 0] for value in cv2.meanStdDev(template, mask=mask))
    mean_b, std_b = (value[0, 0] for value in cv2.meanStdDev(warped, mask=mask))
    if std_a <= 1e-12 or std_b <= 1e-12:
        return 0.0
    covariance = cv2.mean(cv2.multiply(template, warped), mask=mask)[0] - mean_a * mean_b
    return float(covariance / (std_a * std_b))


def rotation_scale(shape: tuple[int, int], rotation_deg: float, scale: float) -> np.ndarray:
    """(3, 3) rotation by ``rotation_deg`` (counter-clockwise as displayed) and ``scale`` about
    the centre of a ``shape = (H, W)`` frame."""
    centre = ((shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0)
    return np.vstack([cv2.getRotationMatrix2D(centre, rotation_deg, scale), (0.0, 0.0, 1.0)])


def phase_shift(template: np.ndarray, moving: np.ndarray, window: np.ndarray) -> np.ndarray:
    """(3, 3) translation ``T`` with ``moving(T @ x) ~ template(x)``, by phase correlation."""
    (dx, dy), _ = cv2.phaseCorrelate(template, moving, window)
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def global_candidates(
    template: np.ndarray,
    moving: np.ndarray,
    *,
    rotations_deg: Sequence[float] = DEFAULT_ROTATIONS_DEG,
    scales: Sequence[float] = DEFAULT_SCALES,
    keep: int = 3,
    min_separation_px: float = 4.0,
) -> list[GlobalStart]:
    """The best rotations, scales and shifts aligning two edge maps of one size, best first.

    Parameters
    ----------
    template, moving : (H, W) float32 ndarrays, edge maps
        (:func:`preprocessing.edge_maps.gradient_magnitude`)
    rotations_deg, scales : the candidates tried (``(0.0,)`` and ``(1.0,)`` = translation only)
    keep : how many candidates to return at most (ECC then picks among them)
    min_separation_px : a candidate whose corners lie within this (mean, pixels of these maps)
        of a better one's is the same start and is dropped

    Returns
    -------
    list of :class:`GlobalStart`, by falling correlation, at least one.

    Raises
    ------
    ValueError
        Maps of different shapes, or an empty grid.
    """
    if template.shape != moving.shape:
        raise ValueError(
            f"global_candidates needs maps of one size, got {template.shape} and {moving.shape}"
        )
    if not len(rotations_deg) or not len(scales):
        raise ValueError("global_candidates needs at least one rotation and one scale")
    window = cv2.createHanningWindow((template.shape[1], template.shape[0]), cv2.CV_32F)
    found = []
    for scale in scales:
        for rotation in rotations_deg:
            turn = rotation_scale(template.shape, rotation, scale)
            turned = warp_to_template(moving, turn, template.shape)
            warp = turn @ phase_shift(template, turned, window)
            correlation = overlap_correlation(template, moving, warp)
            found.append(GlobalStart(warp, correlation, float(rotation), float(scale)))
    found.sort(key=lambda start: -start.correlation)
    height, width = template.shape
    corners = np.array(
        [[0, 0, 1], [width - 1, 0, 1], [width - 1, height - 1, 1], [0, height - 1, 1]], float
    ).T
    kept: list[GlobalStart] = []
    for candidate in found:
        placed = candidate.warp @ corners
        if all(
            np.mean(np.hypot(*(placed[:2] - other.warp[:2] @ corners))) >= min_separation_px
            for other in kept
        ):
            kept.append(candidate)
        if len(kept) == keep:
            break
    return kept
