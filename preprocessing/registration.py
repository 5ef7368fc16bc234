"""Visual-thermal registration: the transform that maps the thermal frame onto the visual frame.

The two cameras of a rig do not see the same pixel: the thermal camera sits beside the colour one,
with another lens and resolution (the loss of TRF's true positives the dissertation blames on it).
:func:`register_pair` estimates the (3, 3) matrix ``H`` with ``visual ~ H @ thermal`` on pixel
coordinates ``(column, row, 1)`` (OpenCV's convention, pixel centres at integers), for one of the
models of :mod:`preprocessing.planar_transforms`: ``translation``, ``similarity`` (rotation, one
scale, shift), ``affine``, ``homography``.

Cross-spectral, coarse to fine:

1. both frames to grey; the thermal frame resampled to the visual frame's size (the size ratio is
   the first guess of the scale) and both shrunk to at most ``max_side`` pixels;
2. a pyramid of polarity-free edge maps (:mod:`preprocessing.edge_maps`);
3. a global start on the coarsest level (:func:`preprocessing.global_alignment.global_candidates`:
   phase correlation over a grid of rotations and scales), so that tens of pixels and ~10 degrees
   converge; ECC runs from the best few starts there and the best-correlating one goes on;
4. :func:`cv2.findTransformECC` level by level, the thermal edges as template (their sparse
   structure picks the pixels compared, so visual texture where the temperature is flat does not
   pull the estimate); affine below the finest level for the similarity, affine and homography
   models, and a similarity is the affine estimate projected onto rotation + scale (ECC has no
   similarity motion);
5. a last polish on the finest level that matches edge orientation as well as strength
   (:func:`preprocessing.edge_maps.orientation_edges`).

Confidence: ``correlation``, the ECC correlation of the finest level's edge magnitudes, and
``level_disagreement_px``, how far (mean over the thermal frame's corners, visual pixels) the final
estimate lies from the next-coarser level's. A pair is trustworthy when the correlation is at least
``min_correlation``, the disagreement at most ``max_level_disagreement`` pixels of that coarser
level (its own precision: a level half as fine may be off by twice as many visual pixels) and the
thermal frame
lands as a convex quadrilateral of plausible size; otherwise :attr:`PairRegistration.refusal`
says why. A fixed rig's pairs are combined by :mod:`preprocessing.rig_registration`.

NumPy/OpenCV only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from preprocessing.edge_maps import DEFAULT_SIGMA_PX, gradient_magnitude, orientation_edges, to_grey
from preprocessing.global_alignment import (
    DEFAULT_ROTATIONS_DEG,
    DEFAULT_SCALES,
    global_candidates,
)
from preprocessing.planar_transforms import (
    apply_matrix,
    check_model,
    frame_corners,
    mean_corner_error,
    nearest_model,
    pixel_scaling,
)

_FINE_MOTION = {
    "translation": cv2.MOTION_TRANSLATION,
    "similarity": cv2.MOTION_AFFINE,
    "affine": cv2.MOTION_AFFINE,
    "homography": cv2.MOTION_HOMOGRAPHY,
}
MAX_AREA_RATIO = 16.0  # a thermal frame landing 16x larger or smaller than the visual: refused


@dataclass(frozen=True)
class RegistrationOptions:
    """Settings of :func:`register_pair` (pixels are visual-frame pixels unless said otherwise).

    Attributes
    ----------
    max_side : longest side the frames are shrunk to before registering (speed vs precision)
    coarsest_side : longest side of the pyramid's coarsest level, where the global search runs
    sigma_px : edge-map smoothing per level, pixels of that level
    iterations : ECC iterations per level, coarsest first (the last value repeats)
    orientation_iterations : ECC iterations of the finest level's orientation polish
        (three-channel, so slower; 0 = no polish)
    min_correlation : lowest finest-level edge correlation of a trustworthy pair
    max_level_disagreement : most a trustworthy estimate may lie from the next-coarser one, in
        pixels of that coarser level
    global_candidates : how many of the global search's best starts ECC tries
    rotations_deg, scales : the global search's grid (translation: no rotation, no scale)
    """

    max_side: int = 640
    coarsest_side: int = 160
    sigma_px: float = DEFAULT_SIGMA_PX
    iterations: tuple[int, ...] = (20, 10, 8)
    orientation_iterations: int = 4
    min_correlation: float = 0.25
    max_level_disagreement: float = 1.5
    global_candidates: int = 2
    rotations_deg: tuple[float, ...] = DEFAULT_ROTATIONS_DEG
    scales: tuple[float, ...] = DEFAULT_SCALES


@dataclass(frozen=True)
class PairRegistration:
    """One pair's estimate.

    Attributes
    ----------
    matrix : (3, 3) float64, thermal pixel -> visual pixel (``visual ~ matrix @ thermal``)
    model : one of :data:`preprocessing.planar_transforms.MODELS`
    correlation : finest-level ECC correlation of the edge maps (-1..1; 0 when ECC failed)
    level_disagreement_px : mean corner distance between the final and next-coarser estimates
    visual_shape, thermal_shape : (H, W) of the frames registered
    refusal : why the estimate is not trustworthy, or None
    """

    matrix: np.ndarray
    model: str
    correlation: float
    level_disagreement_px: float
    visual_shape: tuple[int, int]
    thermal_shape: tuple[int, int]
    refusal: str | None = None

    @property
    def trustworthy(self) -> bool:
        """True when nothing refused the estimate."""
        return self.refusal is None


def _resized(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if image.shape == tuple(shape):
        return image
    shrinking = image.shape[0] >= shape[0] and image.shape[1] >= shape[1]
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(image, (shape[1], shape[0]), interpolation=interpolation)


def _level_shapes(shape: tuple[int, int], coarsest_side: int) -> list[tuple[int, int]]:
    """Pyramid level shapes, finest first, halving while the longest side > ``coarsest_side``."""
    shapes = [tuple(shape)]
    while max(shapes[-1]) > coarsest_side and min(shapes[-1]) >= 32:
        height, width = shapes[-1]
        shapes.append((round(height / 2), round(width / 2)))
    return shapes


def _level_motion(model: str, level: int) -> int:
    """ECC motion per pyramid level: the model's own at the finest (0), affine below it."""
    if level == 0 or model == "translation":
        return _FINE_MOTION[model]
    return cv2.MOTION_AFFINE


def _ecc(thermal_edges, visual_edges, matrix, motion, iterations) -> tuple[float, np.ndarray]:
    """ECC with the thermal edges as template; ``matrix`` maps thermal to visual pixels of this
    level, as the result does. Raises cv2.error when ECC does not converge."""
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iterations), 1e-5)
    homography = motion == cv2.MOTION_HOMOGRAPHY
    start = (matrix / matrix[2, 2] if homography else matrix[:2]).astype(np.float32)
    correlation, found = cv2.findTransformECC(
        thermal_edges, visual_edges, start, motion, criteria, None, 1
    )
    found = found.astype(np.float64)
    if not homography:
        found = np.vstack([found, (0.0, 0.0, 1.0)])
    return float(correlation), found / found[2, 2]


def _ecc_failure(error: cv2.error, shape: tuple[int, int]) -> str:
    lines = str(error).strip().splitlines()
    return (
        f"ECC did not converge at {shape[1]}x{shape[0]} px ({lines[-1] if lines else 'cv2.error'})"
    )


def _coarse_to_fine(
    visual_levels: list[np.ndarray], thermal_levels: list[np.ndarray], model: str,
    options: RegistrationOptions,
) -> tuple[list[np.ndarray], float, str | None]:  # fmt: skip
    """Per-level estimates (thermal -> visual pixels of the finest level), coarsest first; the
    finest level's correlation; why it stopped early, or None."""
    shapes = [grey.shape for grey in visual_levels]
    to_level = [pixel_scaling(shapes[0], shape) for shape in shapes]
    visual_edges = [gradient_magnitude(grey, options.sigma_px) for grey in visual_levels]
    thermal_edges = [gradient_magnitude(grey, options.sigma_px) for grey in thermal_levels]
    coarsest = len(shapes) - 1
    translation = model == "translation"
    starts = global_candidates(
        visual_edges[coarsest],
        thermal_edges[coarsest],
        rotations_deg=(0.0,) if translation else options.rotations_deg,
        scales=(1.0,) if translation else options.scales,
        keep=options.global_candidates,
    )
    best, failure = None, None
    for start in starts:  # global starts map visual to thermal pixels
        try:
            found = _ecc(thermal_edges[coarsest], visual_edges[coarsest],
                         np.linalg.inv(start.warp), _level_motion(model, coarsest),
                         options.iterations[0])  # fmt: skip
        except cv2.error as error:
            failure = _ecc_failure(error, shapes[coarsest])
            continue
        if best is None or found[0] > best[0]:
            best = found
    if best is None:
        start = to_level[coarsest]
        return [np.linalg.inv(start) @ np.linalg.inv(starts[0].warp) @ start], 0.0, failure
    correlation, level_matrix = best
    estimates = []
    for depth, level in enumerate(range(coarsest, -1, -1)):
        if depth:
            level_matrix = to_level[level] @ estimates[-1] @ np.linalg.inv(to_level[level])
            iterations = options.iterations[min(depth, len(options.iterations) - 1)]
            try:
                correlation, level_matrix = _ecc(thermal_edges[level], visual_edges[level],
                                                 level_matrix, _level_motion(model, level),
                                                 iterations)  # fmt: skip
            except cv2.error as error:
                return estimates, 0.0, _ecc_failure(error, shapes[level])
        if model == "similarity":
            level_matrix = nearest_model(level_matrix, "similarity", shapes[level])
        estimates.append(np.linalg.inv(to_level[level]) @ level_matrix @ to_level[level])
    if options.orientation_iterations > 0:
        try:
            _, polished = _ecc(orientation_edges(thermal_levels[0], options.sigma_px),
                               orientation_edges(visual_levels[0], options.sigma_px),
                               estimates[-1], _level_motion(model, 0),
                               options.orientation_iterations)  # fmt: skip
        except cv2.error as error:
            return estimates, 0.0, _ecc_failure(error, shapes[0])
        if model == "similarity":
            polished = nearest_model(polished, "similarity", shapes[0])
        estimates[-1] = polished
    return estimates, correlation, None


def _implausible(matrix: np.ndarray, visual_shape, thermal_shape) -> str | None:
    """Why the thermal frame cannot land where ``matrix`` puts it, or None."""
    landed = apply_matrix(matrix, frame_corners(thermal_shape)).astype(np.float32)
    if not np.all(np.isfinite(landed)) or not cv2.isContourConvex(landed):
        return "the estimate folds the thermal frame (not a convex quadrilateral)"
    ratio = cv2.contourArea(landed) / float(visual_shape[0] * visual_shape[1])
    if not 1.0 / MAX_AREA_RATIO <= ratio <= MAX_AREA_RATIO:
        return f"the estimate makes the thermal frame {ratio:.3g} times the visual frame's area"
    return None


def register_pair(
    visual: np.ndarray,
    thermal: np.ndarray,
    model: str = "similarity",
    options: RegistrationOptions = RegistrationOptions(),  # noqa: B008 - frozen dataclass
) -> PairRegistration:
    """Estimate the transform that maps ``thermal`` onto ``visual``.

    Parameters
    ----------
    visual : (H, W, 3) RGB or (H, W) grey ndarray, any numeric dtype
    thermal : (h, w) ndarray (``preprocessing.image_io.read_thermal``) or (h, w, 3) grey-coded;
        either polarity; its size may differ from the visual frame's
    model : one of :data:`preprocessing.planar_transforms.MODELS`
    options : :class:`RegistrationOptions`

    Returns
    -------
    :class:`PairRegistration`; check :attr:`~PairRegistration.trustworthy` before using it.

    Raises
    ------
    ValueError
        An unknown model, frames of another shape, under 16 px a side, or holding NaN / inf.
    """
    check_model(model)
    visual_grey, thermal_grey = to_grey(visual, "visual frame"), to_grey(thermal, "thermal frame")
    visual_shape, thermal_shape = visual_grey.shape, thermal_grey.shape
    factor = min(1.0, options.max_side / max(visual_shape))
    work = (max(16, round(visual_shape[0] * factor)), max(16, round(visual_shape[1] * factor)))
    shapes = _level_shapes(work, options.coarsest_side)
    estimates, correlation, refusal = _coarse_to_fine(
        [_resized(visual_grey, shape) for shape in shapes],
        [_resized(thermal_grey, shape) for shape in shapes],
        model,
        options,
    )
    # work pixels -> original pixels of each frame
    visual_to_work = pixel_scaling(visual_shape, work)
    thermal_to_work = pixel_scaling(thermal_shape, work)
    estimates = [np.linalg.inv(visual_to_work) @ m @ thermal_to_work for m in estimates]
    matrix = estimates[-1] / estimates[-1][2, 2]
    disagreement = (
        mean_corner_error(estimates[-1], estimates[-2], thermal_shape)
        if len(estimates) > 1
        else 0.0
    )
    if refusal is None and correlation < options.min_correlation:
        refusal = (
            f"edge correlation {correlation:.3f} < {options.min_correlation} (frames too unlike)"
        )
    # one pixel of the next-coarser level, in visual pixels
    coarser_pixel = max(visual_shape) / max(shapes[1]) if len(shapes) > 1 else 1.0
    allowed = options.max_level_disagreement * coarser_pixel
    if refusal is None and disagreement > allowed:
        refusal = (
            f"the finest level moved the estimate {disagreement:.2f} px > {allowed:.2f} px "
            f"({options.max_level_disagreement} px of the coarser level; pyramid levels disagree)"
        )
    if refusal is None:
        refusal = _implausible(matrix, visual_shape, thermal_shape)
    return PairRegistration(
        matrix, model, float(correlation), float(disagreement), tuple(visual_shape),
        tuple(thermal_shape), refusal,
    )  # fmt: skip
