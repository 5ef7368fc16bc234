"""The thesis's own MNDVI and TRF composition, as vegdetect_IRR.m (dissertation A.7) builds them.

What the listing does (line numbers of ``../shared/thesis/dissertation.txt``):

1. ``biVeg = irCompare(im, ir, T, 'NDVI')`` with ``T = 0.9`` (~7677-7681): a *fixed* threshold on
   the index of the red band and the IR frame, here ``mndvi(red, IR) > 0.9``
   (:func:`index_mask_thesis`);
2. ``biColor = colorCompare(im)``, "Select Green and Brown" (~7685-7686): a colour selection
   (:func:`colour_selection`);
3. ``biTotal1 = biColor | biVeg`` (~7695), the vegetation highlighting;
4. ``J``: region 1 of the genetic clustering of the IR frame (GACluster.m, A.9, written to
   ``irrg*.jpg`` and read back, ~7655-7660 and ~7703), with the gate of its cost from
   ``VThreshold`` / ``OptimumThreshold``;
5. ``veg_final = biTotal1 & J`` (~7710): the TRF mask. No morphological step touches it
   (``morphOps`` results are drawn only).

The listing scores ``biColor`` alone as its "MNDVI" (``MNDVIArea = nnz(biColor)``, ``mndviFP`` from
``biColor``, ~7722-7730); the issue and the text (Table 14: "apply the MNDVI vegetation index")
call the index-plus-colour selection the MNDVI result. Both are exposed:
:attr:`ThesisTrfResult.colour` (the listing's scored "MNDVI") and
:attr:`ThesisTrfResult.mndvi_mask` (``biColor | biVeg``).

Not in the listings, so ours (``docs/thesis.md`` says so row by row):

- ``colorCompare``: green = G is the largest channel; brown = R > G > B with hue 15-45 degrees,
  saturation >= 0.2 and value <= 0.65 (a dark orange);
- ``irCompare``: ``(IR - red) / (IR + red) > T``, the MNDVI of eq. 16;
- ``VThreshold``: the band ``(T1, T2)`` between the triangle threshold (the text's "triangle
  threshold method", line ~3244) and Otsu's threshold (the "optimization for T of equation (21)");
- ``OptimumThreshold``: passes ``(T1, T2)`` on as the gate ``(TO1, TO2)``, so the gate compares
  the nearest-centre *distances* with grey levels, as the listing's comparison does;
- which cluster is vegetation: the listing keeps region 1, whose meaning depends on the run; we
  take the cooler centre by day and the warmer by night (the thermal physics of chapter 3.2).

NumPy/OpenCV/SciPy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from preprocessing.genetic import (
    THESIS_GENERATIONS,
    THESIS_POPULATION,
    ThesisClusters,
    genetic_clusters_thesis,
)
from preprocessing.indices import mndvi
from preprocessing.thermal import threshold_otsu, threshold_triangle
from preprocessing.trf import check_pair

THESIS_INDEX_THRESHOLD = 0.9
"""vegdetect_IRR.m's ``T = 0.9`` for ``irCompare`` (line ~7677)."""
BROWN_HUE_DEGREES = (15.0, 45.0)
BROWN_MIN_SATURATION = 0.2
BROWN_MAX_VALUE = 0.65 * 255.0


def colour_selection(visual_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Green and brown pixels of a true-colour frame (our reading of colorCompare, not listed).

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB

    Returns
    -------
    green : (H, W) bool, G > R and G > B
    brown : (H, W) bool, R > G > B, hue in :data:`BROWN_HUE_DEGREES`, saturation
        ``(R - B) / R >= 0.2``, value ``R <= 0.65 * 255``

    Examples
    --------
    >>> frame = np.array([[[40, 120, 30], [120, 80, 40], [200, 200, 200]]], np.uint8)
    >>> [m.astype(int).tolist() for m in colour_selection(frame)]
    [[[1, 0, 0]], [[0, 1, 0]]]
    """
    rgb = np.asarray(visual_rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"visual_rgb must be (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    r, g, b = (rgb[:, :, i].astype(np.float32) for i in range(3))
    green = (g > r) & (g > b)
    ordered = (r > g) & (g > b)
    spread = np.where(ordered, r - b, 1.0)
    hue = 60.0 * (g - b) / spread
    saturation = np.where(ordered, (r - b) / np.maximum(r, 1.0), 0.0)
    brown = (
        ordered
        & (hue >= BROWN_HUE_DEGREES[0])
        & (hue <= BROWN_HUE_DEGREES[1])
        & (saturation >= BROWN_MIN_SATURATION)
        & (r <= BROWN_MAX_VALUE)
    )
    return green, brown


def index_mask_thesis(
    visual_rgb: np.ndarray, ir: np.ndarray, threshold: float = THESIS_INDEX_THRESHOLD
) -> np.ndarray:
    """irCompare(im, ir, T, 'NDVI'): ``mndvi(red, IR) > T``, a fixed threshold (T = 0.9).

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB
    ir : (H, W) IR frame (uint8, uint16 or float 0-255, see :func:`preprocessing.trf.check_pair`)
    threshold : float in [-1, 1]

    Returns
    -------
    (H, W) bool ndarray.
    """
    visual_rgb, ir = check_pair(visual_rgb, ir)
    return mndvi(visual_rgb[:, :, 0], ir) > np.float32(threshold)


def thesis_band(ir_levels: np.ndarray) -> tuple[float, float]:
    """Our reading of VThreshold: the band between the triangle and Otsu thresholds.

    Parameters
    ----------
    ir_levels : (H, W) uint8 IR frame

    Returns
    -------
    (T1, T2) with T1 <= T2, grey levels.

    Raises
    ------
    ValueError
        A frame with a single grey level.
    """
    triangle = threshold_triangle(ir_levels)
    otsu = threshold_otsu(ir_levels)
    return (min(triangle, otsu), max(triangle, otsu))


@dataclass(frozen=True)
class ThesisTrfResult:
    """Every stage of :func:`trf_thesis_details`.

    Attributes
    ----------
    mask : (H, W) bool, the TRF ``(colour | index) & J``
    colour : (H, W) bool, ``biColor`` (green or brown), the listing's scored "MNDVI"
    index_mask : (H, W) bool, ``biVeg`` = ``mndvi > index_threshold``
    mndvi_mask : (H, W) bool, ``biColor | biVeg``
    clusters : :class:`preprocessing.genetic.ThesisClusters`, the genetic clustering
    vegetation_cluster : int, the cluster taken as ``J``
    thermal_region : (H, W) bool, ``J``
    band : (T1, T2), grey levels
    index_threshold : float
    time_of_day : "day" or "night"
    """

    mask: np.ndarray
    colour: np.ndarray
    index_mask: np.ndarray
    mndvi_mask: np.ndarray
    clusters: ThesisClusters
    vegetation_cluster: int
    thermal_region: np.ndarray
    band: tuple[float, float]
    index_threshold: float
    time_of_day: str


def trf_thesis_details(
    visual_rgb: np.ndarray,
    ir: np.ndarray,
    *,
    time_of_day: str = "day",
    index_threshold: float = THESIS_INDEX_THRESHOLD,
    population: int = THESIS_POPULATION,
    generations: int = THESIS_GENERATIONS,
    seed: int = 0,
) -> ThesisTrfResult:
    """vegdetect_IRR.m's composition: ``(colour | mndvi > 0.9) & J`` (see the module docstring).

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB
    ir : (H, W) IR frame, uint8/uint16/float 0-255 (rounded to grey levels for the clustering)
    time_of_day : "day" (vegetation = the cooler cluster) or "night" (the warmer)
    index_threshold : float, ``T`` of irCompare (0.9)
    population, generations : the genetic search's (200, 50)
    seed : seed of the genetic search

    Returns
    -------
    :class:`ThesisTrfResult`.

    Raises
    ------
    TypeError, ValueError
        Bad frames (:func:`preprocessing.trf.check_pair`), ``time_of_day`` not "day"/"night", or a
        flat IR frame (no band).
    """
    if time_of_day not in ("day", "night"):
        raise ValueError(f"time_of_day must be 'day' or 'night' here, got {time_of_day!r}")
    visual_rgb, ir_scaled = check_pair(visual_rgb, ir)
    levels = np.clip(np.rint(ir_scaled), 0, 255).astype(np.uint8)
    index_mask = mndvi(visual_rgb[:, :, 0], ir_scaled) > np.float32(index_threshold)
    green, brown = colour_selection(visual_rgb)
    colour = green | brown
    band = thesis_band(levels)
    clusters = genetic_clusters_thesis(
        levels, band, population=population, generations=generations, seed=seed
    )
    brightness = clusters.centres.mean(axis=1)
    vegetation = int(np.argmin(brightness) if time_of_day == "day" else np.argmax(brightness))
    region = clusters.labels == vegetation
    highlighted = colour | index_mask
    return ThesisTrfResult(
        mask=highlighted & region,
        colour=colour,
        index_mask=index_mask,
        mndvi_mask=highlighted,
        clusters=clusters,
        vegetation_cluster=vegetation,
        thermal_region=region,
        band=band,
        index_threshold=float(index_threshold),
        time_of_day=time_of_day,
    )
