"""The thermal-region fusion (TRF) of Table 14, and the MNDVI mask it starts from.

Pipeline (dissertation, chapter 3.2, Table 14; MATLAB vegdetect_IRR.m):

1. **MNDVI mask**: ``mndvi(red, IR) > threshold`` with the threshold chosen automatically per
   frame (Otsu's criterion on the index histogram, eq. 21-22), then a 3x3 morphological opening
   that removes isolated pixels (the morphological step of vegdetect_IRR.m);
2. **thermal region**: the vegetation thermal band ``(T1, T2)``, grown from seeds = MNDVI pixels
   inside the band (connected components, 8-connected). By default the frame is split into
   three thermal classes (three-level Otsu, or the genetic search with 3 clusters): by day the
   sky is the coldest surface in long-wave IR, vegetation next, sun-heated ground the warmest,
   so the band is the middle class. By night vegetation is warmer than the ground (which
   radiates to the clear sky) but far cooler than people and animals, so the warmest class is
   the warm bodies, not the vegetation: the night frame is split into the populations the
   physics predicts, sky < skyline mixed pixels < ground < vegetation < warm bodies (five-level
   Otsu), and the band is the class just below the warmest
   (:func:`preprocessing.thermal.night_band`). With ``thermal_classes=2``
   (frames that do not see the sky) the band is the cool class by day, and by night the middle
   class of ground < vegetation < warm bodies;
3. **fusion**: intersection (a pixel must look like vegetation in colour *and* in temperature:
   fewer false detections, the TRF of Table 14) or union (the MNDVI mask plus the thermal
   regions it touches: more vegetation found);
4. optional **colour check** (vegdetect_IRR.m's colour step): excess green ``2G - R - B > 0``,
   which refuses grey, brown and red surfaces. Off by default: it assumes a true-colour visual
   frame (false for red + NIR composites such as CWFID's, where G is the NIR band);
5. a final 3x3 opening.

Inputs: ``visual_rgb`` (H, W, 3) uint8 RGB (``preprocessing.image_io.read_visual``); ``ir`` (H, W)
thermal or near-IR frame, uint8, uint16 or float. uint16 IR gets the kit's thermal normalisation
(``preprocessing.image_io.normalise_thermal``: percentile stretch to 0-255), float IR is taken to be
on the 0-255 scale already.

NumPy/OpenCV only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from preprocessing.genetic import genetic_thresholds
from preprocessing.image_io import normalise_thermal
from preprocessing.indices import mndvi
from preprocessing.thermal import (
    NIGHT_CLASSES_GROUND,
    NIGHT_CLASSES_WITH_SKY,
    check_time_of_day,
    histogram,
    in_band,
    infer_time_of_day,
    night_band,
    region_grow,
    threshold_multiotsu,
    threshold_otsu,
    uniform_histogram,
    vegetation_band,
)

Fusion = Literal["intersection", "union"]
FUSIONS = ("intersection", "union")
THERMAL_SPLITS = ("otsu", "genetic")
INDEX_EDGES = np.linspace(-1.0, 1.0, 257)  # 256 bins of width 1/128 over the index range
_OPENING_KERNEL = np.ones((3, 3), np.uint8)


def check_pair(visual_rgb: np.ndarray, ir: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a visual/IR pair; return (visual uint8 (H, W, 3), IR float32 (H, W) 0-255 scale).

    Raises
    ------
    TypeError
        A visual frame that is not uint8, or an IR frame that is not uint8, uint16 or float.
    ValueError
        Wrong shapes, visual and IR of different sizes, or NaN/inf in a float IR frame.
    """
    visual_rgb = np.asarray(visual_rgb)
    ir = np.asarray(ir)
    if visual_rgb.ndim != 3 or visual_rgb.shape[2] != 3:
        raise ValueError(f"visual_rgb must be (H, W, 3) RGB, got shape {visual_rgb.shape}")
    if visual_rgb.dtype != np.uint8:
        raise TypeError(f"visual_rgb must be uint8, got {visual_rgb.dtype}")
    if ir.ndim != 2:
        raise ValueError(f"ir must be a (H, W) single-channel frame, got shape {ir.shape}")
    if ir.shape != visual_rgb.shape[:2]:
        raise ValueError(
            f"visual frame is {visual_rgb.shape[1]}x{visual_rgb.shape[0]} but IR frame is "
            f"{ir.shape[1]}x{ir.shape[0]} (width x height); register or resize the IR frame"
        )
    if ir.dtype == np.uint16:
        ir_scaled = normalise_thermal(ir, source="ir")
    elif ir.dtype == np.uint8 or np.issubdtype(ir.dtype, np.floating):
        ir_scaled = ir.astype(np.float32, copy=False)
        if not np.isfinite(ir_scaled).all():
            raise ValueError("ir contains NaN or inf values; clean or mask them first")
    else:
        raise TypeError(f"ir has dtype {ir.dtype}; expected uint8, uint16 or float")
    return visual_rgb, ir_scaled


def index_threshold(index: np.ndarray) -> float:
    """Automatic MNDVI threshold of one frame: Otsu's criterion on the index histogram.

    Parameters
    ----------
    index : (H, W) float ndarray in [-1, 1]

    Returns
    -------
    float in [-1, 1]; vegetation = ``index > threshold``.
    """
    counts = uniform_histogram(index, INDEX_EDGES)
    return threshold_otsu(hist=counts, edges=INDEX_EDGES)


def open_mask(mask: np.ndarray) -> np.ndarray:
    """3x3 morphological opening of a boolean mask (removes specks one or two pixels wide)."""
    opened = cv2.morphologyEx(mask.view(np.uint8), cv2.MORPH_OPEN, _OPENING_KERNEL)
    return opened.view(bool)


def _excess_green(visual_rgb: np.ndarray) -> np.ndarray:
    """Excess green ``2G - R - B`` of a (H, W, 3) uint8 RGB frame, (H, W) int16."""
    rgb = visual_rgb.astype(np.int16)
    return 2 * rgb[:, :, 1] - rgb[:, :, 0] - rgb[:, :, 2]


def excess_green_mask(visual_rgb: np.ndarray) -> np.ndarray:
    """Pixels that look green: excess green ``2G - R - B`` above its Otsu threshold.

    Used as the colour cue that decides day/night polarity (``time_of_day="auto"``). On red + NIR
    composites whose G channel is the NIR band (R == B == red, e.g. CWFID) ``2G - R - B`` is
    ``2 (NIR - red)``, still a vegetation cue.

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB

    Returns
    -------
    (H, W) bool ndarray (all False on a frame with a single excess-green value).
    """
    excess = _excess_green(visual_rgb).astype(np.float32)
    if float(excess.max()) <= float(excess.min()):
        return np.zeros(excess.shape, bool)
    return excess > np.float32(threshold_otsu(excess))


def _genetic_band(
    thresholds: np.ndarray, polarity: str, low: float, high: float
) -> tuple[float, float]:
    """The vegetation band from genetic-search thresholds, as vegetation_band does for Otsu's.

    By day: the cool class (one threshold) or the middle class (two). By night the search is run
    with the classes of ``night_band`` (warm bodies included), and the band is the class just
    below the warmest.
    """
    if polarity == "night":
        return float(thresholds[-2]), float(thresholds[-1])
    if thresholds.size == 1:
        return low, float(thresholds[0])
    return float(thresholds[0]), float(thresholds[1])


def _check_fusion(fusion: str) -> None:
    if fusion not in FUSIONS:
        raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")


def fuse_masks(
    mndvi_mask: np.ndarray,
    thermal_region: np.ndarray,
    fusion: Fusion = "intersection",
    colour_check_rgb: np.ndarray | None = None,
) -> np.ndarray:
    """Steps 3-5 of the pipeline: fuse the MNDVI mask with the thermal region, then open.

    Every fusion of one frame starts from the same MNDVI mask and thermal region, so a caller
    that wants both (the CLI's ``trf`` and ``trf_union``) fuses the :class:`TrfResult` of one
    :func:`trf_details` call twice instead of running the pipeline twice.

    Parameters
    ----------
    mndvi_mask : (H, W) bool ndarray, :attr:`TrfResult.mndvi_mask`
    thermal_region : (H, W) bool ndarray, :attr:`TrfResult.thermal_region`
    fusion : "intersection" (default) or "union"
    colour_check_rgb : (H, W, 3) uint8 RGB, optional; when given, only pixels with excess green
        ``2G - R - B > 0`` are kept (the colour check, true-colour frames only)

    Returns
    -------
    (H, W) bool ndarray, True = vegetation.

    Raises
    ------
    ValueError
        An unknown ``fusion``.
    """
    _check_fusion(fusion)
    fused = mndvi_mask & thermal_region if fusion == "intersection" else mndvi_mask | thermal_region
    if colour_check_rgb is not None:
        fused &= _excess_green(colour_check_rgb) > 0
    return open_mask(fused)


def mndvi_mask(
    visual_rgb: np.ndarray, ir: np.ndarray, threshold: float | None = None, *, opening: bool = True
) -> np.ndarray:
    """MNDVI vegetation mask: ``mndvi(red, IR) > threshold``, then a 3x3 opening.

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB
    ir : (H, W) thermal or near-IR frame (uint8, uint16 or float; see module docstring)
    threshold : float in [-1, 1], optional; None = automatic per frame (:func:`index_threshold`)
    opening : bool, apply the 3x3 opening (default True)

    Returns
    -------
    (H, W) bool ndarray, True = vegetation.
    """
    visual_rgb, ir = check_pair(visual_rgb, ir)
    index = mndvi(visual_rgb[:, :, 0], ir)
    if threshold is None:
        threshold = index_threshold(index)
    mask = index > np.float32(threshold)
    return open_mask(mask) if opening else mask


@dataclass(frozen=True)
class TrfResult:
    """Every stage of :func:`trf_details`, for plots and diagnostics.

    Attributes
    ----------
    mask : (H, W) bool, the fused TRF mask
    index : (H, W) float32, the MNDVI index
    index_threshold : float, the MNDVI threshold used
    mndvi_mask : (H, W) bool
    thermal_region : (H, W) bool, band pixels connected to an MNDVI seed
    band : (T1, T2), the vegetation thermal band in IR units (0-255 scale)
    thermal_split : float, the cool/warm threshold that gave the band
    time_of_day : "day" or "night", as given or as inferred
    """

    mask: np.ndarray
    index: np.ndarray
    index_threshold: float
    mndvi_mask: np.ndarray
    thermal_region: np.ndarray
    band: tuple[float, float]
    thermal_split: float
    time_of_day: str


def trf_details(
    visual_rgb: np.ndarray,
    ir: np.ndarray,
    *,
    fusion: Fusion = "intersection",
    time_of_day: str = "day",
    thermal_split: str = "otsu",
    thermal_classes: int = 3,
    colour_check: bool = False,
    index_threshold_value: float | None = None,
    seed: int = 0,
) -> TrfResult:
    """The TRF pipeline with its intermediate results (see the module docstring).

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB
    ir : (H, W) thermal frame (uint8, uint16 or float)
    fusion : "intersection" (default) or "union"
    time_of_day : "day" (default), "night" or "auto" (inferred: day when the pixels that look
        green, :func:`excess_green_mask`, are cooler than the rest; with ``thermal_classes=3``
        the sky, the coldest of the night's five classes, is left out of the comparison; see
        :func:`preprocessing.thermal.infer_time_of_day`)
    thermal_split : "otsu" (default) or "genetic" (evolutionary search of ``thermal_classes``
        cluster centres, seeded)
    thermal_classes : 3 (default: sky / vegetation / sunlit ground by day, for frames that see the
        sky, as the O-D cameras do) or 2 (cool / warm, for frames of the ground alone), see
        :func:`preprocessing.thermal.vegetation_band`
    colour_check : bool, require excess green ``2G - R - B > 0`` (true-colour frames only)
    index_threshold_value : float, optional; a fixed MNDVI threshold instead of the automatic one
    seed : int, seed of the genetic search

    Returns
    -------
    :class:`TrfResult`.

    Raises
    ------
    TypeError
        Frames of the wrong dtype (see :func:`check_pair`).
    ValueError
        Bad shapes, an unknown ``fusion``/``time_of_day``/``thermal_split``, ``thermal_classes``
        not 2 or 3, or "auto" on a frame where the excess-green cue
        (:func:`excess_green_mask`) covers all or none of the pixels compared.
    """
    _check_fusion(fusion)
    if thermal_split not in THERMAL_SPLITS:
        raise ValueError(f"thermal_split must be one of {THERMAL_SPLITS}, got {thermal_split!r}")
    check_time_of_day(time_of_day)
    if thermal_classes not in (2, 3):
        raise ValueError(f"thermal_classes must be 2 or 3, got {thermal_classes}")
    raw_ir = np.asarray(ir)
    visual_rgb, ir = check_pair(visual_rgb, raw_ir)
    # uint8 frames keep their exact one-bin-per-level histograms in the thermal steps.
    thermal = raw_ir if raw_ir.dtype == np.uint8 else ir
    index = mndvi(visual_rgb[:, :, 0], ir)
    threshold = (
        index_threshold(index) if index_threshold_value is None else float(index_threshold_value)
    )
    colour_mask = open_mask(index > np.float32(threshold))
    low, high = float(thermal.min()), float(thermal.max())
    three_classes = None
    if thermal_classes == 3 and high > low:
        # One histogram of the frame for every thermal threshold of the three-class model.
        counts, edges = histogram(thermal)
        # Fewer than 3 grey levels: no sky to leave out, two classes only.
        if np.count_nonzero(counts) >= 3:
            three_classes = threshold_multiotsu(hist=counts, edges=edges, classes=3)
    if time_of_day == "auto":
        # The sky is the coldest class of the finest thermal model, the night's five classes
        # (sky < skyline mixed pixels < ground < vegetation < warm bodies, see night_band):
        # three classes may merge the sky with a cool ground when a warm body takes a class.
        sky = None
        if three_classes is not None:
            enough = np.count_nonzero(counts) >= NIGHT_CLASSES_WITH_SKY
            coldest = (
                threshold_multiotsu(hist=counts, edges=edges, classes=NIGHT_CLASSES_WITH_SKY)[0]
                if enough
                else three_classes[0]
            )
            sky = thermal <= coldest
        polarity = infer_time_of_day(thermal, excess_green_mask(visual_rgb), exclude=sky)
    else:
        polarity = time_of_day

    if high > low:
        if thermal_split == "genetic":
            levels = thermal if thermal.dtype == np.uint8 else np.round(thermal).astype(np.uint8)
            # By night the frame holds the populations of night_band, warm bodies included.
            n_clusters = thermal_classes
            if polarity == "night":
                n_clusters = (
                    NIGHT_CLASSES_WITH_SKY if thermal_classes == 3 else NIGHT_CLASSES_GROUND
                )
            found = genetic_thresholds(levels, n_clusters, seed=seed).thresholds
            band = _genetic_band(found, polarity, low, high)
        elif three_classes is not None:
            band = (
                three_classes
                if polarity == "day"
                else night_band(hist=counts, edges=edges, high=high)
            )
        else:
            band = vegetation_band(thermal, polarity, n_classes=2)
        split = band[1] if polarity == "day" else band[0]
        candidates = in_band(thermal, band)
    else:  # a flat thermal frame carries no information: every pixel is in the band
        band = (low, high)
        split = low
        candidates = np.ones(thermal.shape, bool)
    region = region_grow(candidates, colour_mask & candidates)
    return TrfResult(
        mask=fuse_masks(colour_mask, region, fusion, visual_rgb if colour_check else None),
        index=index,
        index_threshold=float(threshold),
        mndvi_mask=colour_mask,
        thermal_region=region,
        band=(float(band[0]), float(band[1])),
        thermal_split=float(split),
        time_of_day=polarity,
    )


def trf_mask(
    visual_rgb: np.ndarray,
    ir: np.ndarray,
    *,
    fusion: Fusion = "intersection",
    time_of_day: str = "day",
    thermal_split: str = "otsu",
    thermal_classes: int = 3,
    colour_check: bool = False,
) -> np.ndarray:
    """TRF vegetation mask (Table 14): MNDVI mask fused with the thermal vegetation region.

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB
    ir : (H, W) thermal frame, uint8/uint16/float
    fusion : "intersection" (default, fewer false detections) or "union"
    time_of_day : "day", "night" or "auto"
    thermal_split : "otsu" or "genetic"
    thermal_classes : 3 (default; the frame sees the sky) or 2 (the ground alone)
    colour_check : bool, excess-green colour step (true-colour frames only)

    Returns
    -------
    (H, W) bool ndarray, True = vegetation.
    """
    return trf_details(
        visual_rgb,
        ir,
        fusion=fusion,
        time_of_day=time_of_day,
        thermal_split=thermal_split,
        thermal_classes=thermal_classes,
        colour_check=colour_check,
    ).mask
