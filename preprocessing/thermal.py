"""Thermal regions: histogram and CDF, Otsu and triangle thresholds, the vegetation thermal band
(T1, T2), day/night polarity, and region growing from seeds inside the band.

Physics (dissertation, chapter 3.2): in long-wave infrared, vegetation transpires and has a low
heat capacity, so by day it is cooler than sun-heated pavement, soil and walls (darker in the
frame), and by night it is warmer than ground that radiates to a clear sky (brighter).

Thresholds are scalars in the units of the input (the 0-255 scale of
``preprocessing.image_io.read_thermal`` for frames read by the kit); a pixel belongs to the upper
class when ``value > threshold``.

NumPy/OpenCV only; everything is vectorised (histograms, cumulative sums, connected components).
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

TimeOfDay = Literal["day", "night"]
TIMES_OF_DAY = ("day", "night", "auto")


def _as_image(image: np.ndarray, name: str = "thermal") -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"{name} must be a (H, W) single-channel frame, got shape {image.shape}")
    if image.size == 0:
        raise ValueError(f"{name} is empty")
    if not (np.issubdtype(image.dtype, np.integer) or np.issubdtype(image.dtype, np.floating)):
        raise TypeError(f"{name} has dtype {image.dtype}; expected an integer or float frame")
    return image


def histogram_edges(image: np.ndarray, bins: int = 256) -> np.ndarray:
    """Bin edges used for a frame's histogram.

    uint8 frames get one bin per grey level, centred on the integers (edges -0.5 .. 255.5), so that
    a threshold between bins k and k+1 is ``k + 0.5`` and ``value > threshold`` is exact. Other
    frames get ``bins`` equal bins from their minimum to their maximum.

    Parameters
    ----------
    image : (H, W) ndarray
    bins : int, number of bins for non-uint8 frames

    Returns
    -------
    (bins + 1,) float64 ndarray, ascending.
    """
    image = _as_image(image)
    if image.dtype == np.uint8:
        return np.arange(257, dtype=np.float64) - 0.5
    if bins < 2:
        raise ValueError(f"bins must be >= 2, got {bins}")
    low, high = float(image.min()), float(image.max())
    if high <= low:
        high = low + 1.0
    return np.linspace(low, high, bins + 1)


def histogram(image: np.ndarray, edges: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Grey-level histogram ``n_i`` of a frame (eq. 19: ``p_i = n_i / N``).

    Parameters
    ----------
    image : (H, W) ndarray
    edges : (B + 1,) ndarray, optional; default :func:`histogram_edges`

    Returns
    -------
    counts : (B,) int64 ndarray, ``counts.sum() == image.size``
    edges : (B + 1,) float64 ndarray

    Examples
    --------
    >>> counts, edges = histogram(np.array([[0, 1], [1, 255]], np.uint8))
    >>> counts[[0, 1, 255]].tolist(), counts.sum()
    ([1, 2, 1], np.int64(4))
    """
    image = _as_image(image)
    edges = histogram_edges(image) if edges is None else np.asarray(edges, dtype=np.float64)
    if image.dtype == np.uint8 and edges.size == 257 and edges[0] == -0.5:
        counts = np.bincount(image.ravel(), minlength=256).astype(np.int64)
    else:
        counts = uniform_histogram(image, edges)
    return counts, edges


def uniform_histogram(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Counts of ``values`` in the bins of evenly spaced ``edges`` (B + 1,), like ``np.histogram``
    (the last bin includes its right edge; values outside the edges are not counted), computed
    with one multiply and ``np.bincount`` (several times faster than ``np.histogram``).

    Returns
    -------
    (B,) int64 ndarray.
    """
    edges = np.asarray(edges, dtype=np.float64)
    n_bins = edges.size - 1
    low, high = float(edges[0]), float(edges[-1])
    flat = np.asarray(values).ravel()
    inside = (flat >= low) & (flat <= high)
    if not inside.all():
        flat = flat[inside]
    scale = n_bins / (high - low)
    bins = ((flat - np.float32(low)) * np.float32(scale)).astype(np.int32)
    np.minimum(bins, n_bins - 1, out=bins)
    return np.bincount(bins, minlength=n_bins).astype(np.int64)


def cdf(counts: np.ndarray) -> np.ndarray:
    """Cumulative distribution ``P(k) = sum_{i <= k} p_i`` of a histogram (eq. 20).

    Parameters
    ----------
    counts : (B,) ndarray of non-negative counts

    Returns
    -------
    (B,) float64 ndarray, non-decreasing, last element 1.

    Raises
    ------
    ValueError
        An empty histogram (all counts 0) or negative counts.
    """
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum()
    if total <= 0 or (counts < 0).any():
        raise ValueError("histogram must have non-negative counts and at least one pixel")
    return np.cumsum(counts) / total


def within_class_variance(counts: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Within-class variance of every two-class split of a histogram (eq. 21-22).

    ``sigma_w^2(k) = w0(k) sigma0^2(k) + w1(k) sigma1^2(k)`` where class 0 holds bins ``0..k`` and
    class 1 bins ``k+1..B-1``; ``w`` are class probabilities and ``sigma^2`` class variances of the
    bin centres. Minimising it is Otsu's criterion (the total variance is fixed, so it equals
    maximising the between-class variance).

    Parameters
    ----------
    counts : (B,) ndarray, histogram
    centres : (B,) ndarray, the bins' values

    Returns
    -------
    (B - 1,) float64 ndarray; ``inf`` for splits that leave a class empty.
    """
    p = np.asarray(counts, dtype=np.float64)
    p = p / p.sum()
    v = np.asarray(centres, dtype=np.float64)
    # Centre the values for numerical stability of the cumulative second moments.
    v = v - np.dot(p, v)
    w0 = np.cumsum(p)[:-1]
    s1 = np.cumsum(p * v)[:-1]
    s2 = np.cumsum(p * v * v)[:-1]
    w1 = 1.0 - w0
    total1, total2 = np.dot(p, v), np.dot(p, v * v)
    with np.errstate(invalid="ignore", divide="ignore"):
        # w * sigma^2 = sum p v^2 - (sum p v)^2 / w, per class.
        within = (s2 - s1**2 / w0) + ((total2 - s2) - (total1 - s1) ** 2 / w1)
    occupied = np.cumsum(np.asarray(counts) > 0)
    empty = (occupied[:-1] == 0) | (occupied[:-1] == occupied[-1])
    within[empty] = np.inf
    return np.maximum(within, 0.0)


def otsu_threshold(image: np.ndarray, edges: np.ndarray | None = None) -> float:
    """Otsu's threshold: the exact minimum of the within-class variance over the histogram.

    Parameters
    ----------
    image : (H, W) ndarray (uint8: one bin per grey level; else 256 bins over its range)
    edges : optional bin edges (see :func:`histogram_edges`)

    Returns
    -------
    float: the edge between the two classes; upper class = ``image > threshold``. For uint8 this is
    ``t + 0.5`` where ``t`` is OpenCV's ``THRESH_OTSU`` value.

    Raises
    ------
    ValueError
        A constant frame (no split exists).

    References
    ----------
    Otsu (1979), doi:10.1109/TSMC.1979.4310076; dissertation eq. 21-22.

    Examples
    --------
    >>> otsu_threshold(np.array([[10, 10, 200, 200]], np.uint8))
    10.5
    """
    counts, edges = histogram(image, edges)
    return otsu_threshold_from_histogram(counts, edges)


def otsu_threshold_from_histogram(counts: np.ndarray, edges: np.ndarray) -> float:
    """Otsu's threshold of a histogram given by its counts (B,) and edges (B + 1,)."""
    counts = np.asarray(counts)
    edges = np.asarray(edges, dtype=np.float64)
    centres = 0.5 * (edges[:-1] + edges[1:])
    within = within_class_variance(counts, centres)
    if not np.isfinite(within).any():
        raise ValueError("the frame has a single grey level; no threshold separates two classes")
    k = int(np.argmin(within))  # first minimum, as OpenCV's THRESH_OTSU
    return float(edges[k + 1])


def otsu_thresholds_3(image: np.ndarray, edges: np.ndarray | None = None) -> tuple[float, float]:
    """Two thresholds splitting a frame into three classes (multi-level Otsu, exact).

    Maximises the between-class variance ``sum_c w_c mu_c^2`` (equivalently minimises the
    within-class variance of eq. 21-22 extended to three classes) over every pair of splits of
    the histogram, evaluated at once from cumulative sums (B^2 / 2 pairs for B bins).

    Parameters
    ----------
    image : (H, W) ndarray
    edges : optional bin edges (see :func:`histogram_edges`)

    Returns
    -------
    (t1, t2) floats, t1 < t2: classes ``x <= t1``, ``t1 < x <= t2``, ``x > t2``.

    Raises
    ------
    ValueError
        Fewer than three occupied grey levels.

    References
    ----------
    Liao, Chen & Chung (2001), "A fast algorithm for multilevel thresholding", J. Inf. Sci. Eng.
    """
    counts, edges = histogram(image, edges)
    return otsu_thresholds_3_from_histogram(counts, edges)


def otsu_thresholds_3_from_histogram(counts: np.ndarray, edges: np.ndarray) -> tuple[float, float]:
    """Three-level Otsu thresholds ``(t1, t2)`` of a histogram: counts (B,), edges (B + 1,)."""
    counts = np.asarray(counts)
    edges = np.asarray(edges, dtype=np.float64)
    if np.count_nonzero(counts) < 3:
        raise ValueError("the frame has fewer than 3 grey levels; 3 classes cannot be separated")
    p = counts / counts.sum()
    v = 0.5 * (edges[:-1] + edges[1:])
    v = v - np.dot(p, v)
    w = np.concatenate([[0.0], np.cumsum(p)])  # w[k] = mass of bins < k
    m = np.concatenate([[0.0], np.cumsum(p * v)])
    n_bins = p.size
    # class 0 = bins [0, a), class 1 = [a, b), class 2 = [b, B) with 1 <= a < b <= B - 1.
    a = np.arange(1, n_bins)[:, None]
    b = np.arange(1, n_bins)[None, :]
    w0, m0 = w[a], m[a]
    w1, m1 = w[b] - w[a], m[b] - m[a]
    w2, m2 = 1.0 - w[b], m[-1] - m[b]
    with np.errstate(invalid="ignore", divide="ignore"):
        between = m0**2 / w0 + m1**2 / w1 + m2**2 / w2
    occupied = np.concatenate([[0], np.cumsum(counts > 0)])
    valid = (b > a) & (occupied[a] > 0) & (occupied[b] > occupied[a])
    valid &= occupied[b] < occupied[-1]
    between = np.where(valid, between, -np.inf)
    first, second = np.unravel_index(int(np.argmax(between)), between.shape)
    return float(edges[first + 1]), float(edges[second + 1])


def triangle_threshold(image: np.ndarray) -> float:
    """The triangle threshold (Zack et al. 1977) via OpenCV's ``THRESH_TRIANGLE``.

    Suited to a histogram with one dominant peak and a long tail (a small warm or cool object on
    a uniform background). Non-uint8 frames are quantised to 256 levels over their range first.

    Parameters
    ----------
    image : (H, W) ndarray

    Returns
    -------
    float in the frame's units; upper class = ``image > threshold``.
    """
    image = _as_image(image)
    if image.dtype == np.uint8:
        level, _ = cv2.threshold(image, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_TRIANGLE)
        return float(level) + 0.5
    low, high = float(image.min()), float(image.max())
    if high <= low:
        raise ValueError("the frame has a single value; no threshold separates two classes")
    scale = 255.0 / (high - low)
    quantised = np.clip(np.round((image - low) * scale), 0, 255).astype(np.uint8)
    level, _ = cv2.threshold(quantised, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_TRIANGLE)
    return low + (float(level) + 0.5) / scale


def check_time_of_day(time_of_day: str) -> str:
    """Validate a ``time_of_day`` argument ("day", "night" or "auto")."""
    if time_of_day not in TIMES_OF_DAY:
        raise ValueError(f"time_of_day must be one of {TIMES_OF_DAY}, got {time_of_day!r}")
    return time_of_day


def infer_time_of_day(
    thermal: np.ndarray, vegetation_hint: np.ndarray, exclude: np.ndarray | None = None
) -> TimeOfDay:
    """Decide day/night polarity from where a colour cue sees vegetation.

    Day when the median temperature of the hinted vegetation pixels is below that of the other
    pixels (vegetation cooler than the ground), night otherwise. Pixels in ``exclude`` (e.g. the
    sky, colder than anything by day and by night) take part in neither median.

    Parameters
    ----------
    thermal : (H, W) ndarray
    vegetation_hint : (H, W) bool ndarray, e.g. an excess-green mask
    exclude : (H, W) bool ndarray, optional

    Returns
    -------
    "day" or "night".

    Raises
    ------
    ValueError
        Shapes differ, or the hint covers all or none of the pixels compared.
    """
    thermal = _as_image(thermal)
    hint = np.asarray(vegetation_hint, dtype=bool)
    if hint.shape != thermal.shape:
        raise ValueError(f"vegetation_hint has shape {hint.shape}, thermal {thermal.shape}")
    compared = np.ones(hint.shape, bool) if exclude is None else ~np.asarray(exclude, dtype=bool)
    inside, outside = hint & compared, ~hint & compared
    if not inside.any() or not outside.any():
        raise ValueError(
            "cannot infer day/night: the vegetation hint covers all or none of the frame; pass "
            "time_of_day='day' or 'night' explicitly"
        )
    return "day" if np.median(thermal[inside]) < np.median(thermal[outside]) else "night"


def multi_otsu_thresholds_from_histogram(
    counts: np.ndarray, edges: np.ndarray, n_classes: int
) -> tuple[float, ...]:
    """Exact multi-level Otsu thresholds of a histogram, by dynamic programming.

    Maximises the between-class variance ``sum_c w_c mu_c^2`` over every split of the bins into
    ``n_classes`` contiguous classes, each holding at least one occupied bin. The criterion is a
    sum over classes, so the best split of bins ``[0, j)`` into ``k`` classes extends a best split
    of ``[0, i)`` into ``k - 1``: O(n_classes B^2) for B bins instead of O(B^(n_classes - 1)).

    Parameters
    ----------
    counts : (B,) ndarray, histogram
    edges : (B + 1,) ndarray, its bin edges
    n_classes : int >= 2

    Returns
    -------
    ``n_classes - 1`` ascending floats (bin edges): class ``c`` is ``t_c < x <= t_(c+1)``.

    Raises
    ------
    ValueError
        ``n_classes < 2`` or fewer occupied bins than classes.
    """
    counts = np.asarray(counts)
    edges = np.asarray(edges, dtype=np.float64)
    if n_classes < 2:
        raise ValueError(f"n_classes must be >= 2, got {n_classes}")
    if np.count_nonzero(counts) < n_classes:
        raise ValueError(
            f"the histogram has {np.count_nonzero(counts)} occupied grey levels; "
            f"{n_classes} classes cannot be separated"
        )
    p = counts / counts.sum()
    v = 0.5 * (edges[:-1] + edges[1:])
    v = v - np.dot(p, v)
    mass = np.concatenate([[0.0], np.cumsum(p)])  # mass[k] = mass of bins < k
    moment = np.concatenate([[0.0], np.cumsum(p * v)])
    occupied = np.concatenate([[0], np.cumsum(counts > 0)])
    # cost[i, j] = w mu^2 of the class of bins [i, j); -inf when it holds no occupied bin.
    with np.errstate(invalid="ignore", divide="ignore"):
        cost = (moment[None, :] - moment[:, None]) ** 2 / (mass[None, :] - mass[:, None])
    cost = np.where(occupied[None, :] > occupied[:, None], np.nan_to_num(cost), -np.inf)
    best = cost[0].copy()  # best[j]: best one-class split of bins [0, j)
    choices = []
    for _ in range(n_classes - 1):
        total = best[:, None] + cost  # [i, j]: best split of [0, i), then the class [i, j)
        choice = np.argmax(total, axis=0)
        best = total[choice, np.arange(total.shape[1])]
        choices.append(choice)
    boundaries, end = [], counts.size
    for choice in reversed(choices):
        end = int(choice[end])
        boundaries.append(end)
    return tuple(float(edges[k]) for k in reversed(boundaries))


NIGHT_CLASSES_WITH_SKY = 5
"""Thermal classes of a night frame that sees the sky (see :func:`night_band`)."""
NIGHT_CLASSES_GROUND = 3
"""Thermal classes of a night frame of the ground alone (see :func:`night_band`)."""


def night_band(thermal: np.ndarray, sees_sky: bool = True) -> tuple[float, float]:
    """The night vegetation band ``(T1, T2)``: warmer than the ground, cooler than warm bodies.

    By night the ground and the built surfaces radiate to the clear sky and cool down, vegetation
    (water-rich, with a large heat capacity per area of leaf) stays slightly warmer, and people
    and animals (about 25-37 C at the surface) are far warmer than both. So vegetation is the
    class *just below the warmest* of an exact multi-level Otsu split
    (:func:`multi_otsu_thresholds_from_histogram`), never the warmest class: the two-class rule
    (vegetation = the warm class) returns the people, not the vegetation, in any frame that sees
    a person.

    The classes are the populations the physics predicts. A frame of the ground alone holds three,
    ground < vegetation < warm bodies (:data:`NIGHT_CLASSES_GROUND`). A frame that sees the sky
    holds five (:data:`NIGHT_CLASSES_WITH_SKY`): the sky (the coldest surface in LWIR), the
    pixels along the skyline that mix sky and whatever stands against it (spread thinly over the
    whole range between the sky and the ground, by the optics' blur), ground, vegetation, warm
    bodies. The mixed pixels need their own class: few but far from every mean, they weigh on
    Otsu's variance criterion more than the few-kelvin step between ground and vegetation, and
    with four classes they take the class that should separate the two (measured on the plants18
    night renders: the band then took the ground too).

    The thresholds come from the frame's own histogram only; nothing is tuned. A frame with
    fewer occupied grey levels than classes has fewer populations: the band is then the warm class
    of a two-class Otsu split ``(t, max)``.

    Limitation: in a night frame with no warm body the warmest class is the warmest part of the
    vegetation (or all of it, when another class splits in two), so the band loses those leaves;
    pass an explicit split (``vegetation_band(..., threshold=t)``) for such frames.

    Parameters
    ----------
    thermal : (H, W) ndarray
    sees_sky : bool, the frame sees the sky (five classes) or the ground alone (three)

    Returns
    -------
    (T1, T2) floats, T1 < T2: vegetation is ``T1 < value <= T2``.

    Raises
    ------
    ValueError
        A frame with a single grey level.
    """
    thermal = _as_image(thermal)
    counts, edges = histogram(thermal)
    return night_band_from_histogram(counts, edges, float(thermal.max()), sees_sky)


def night_band_from_histogram(
    counts: np.ndarray, edges: np.ndarray, high: float, sees_sky: bool = True
) -> tuple[float, float]:
    """:func:`night_band` of a frame's histogram: counts (B,), edges (B + 1,), and ``high``, the
    frame's maximum (the band's upper end when there are fewer occupied bins than classes)."""
    n_classes = NIGHT_CLASSES_WITH_SKY if sees_sky else NIGHT_CLASSES_GROUND
    if np.count_nonzero(counts) < n_classes:
        return otsu_threshold_from_histogram(counts, edges), float(high)
    thresholds = multi_otsu_thresholds_from_histogram(counts, edges, n_classes)
    return thresholds[-2], thresholds[-1]


def vegetation_band(
    thermal: np.ndarray,
    time_of_day: TimeOfDay = "day",
    threshold: float | None = None,
    *,
    n_classes: Literal[2, 3] = 2,
) -> tuple[float, float]:
    """The thermal band ``(T1, T2)`` that holds vegetation (VThreshold).

    By day vegetation is cooler than sun-heated ground. Two classes (default): the frame is split
    into cool and warm at ``threshold`` (Otsu's by default, or a genetic-search threshold) and the
    band is the cool class, ``(min, threshold)``. Three classes (``n_classes=3``, for frames that
    also see the sky, the coldest surface in LWIR by day and by night): three-level Otsu gives
    ``t1 < t2`` and vegetation is the middle class (colder than sunlit ground, warmer than the
    sky), ``(t1, t2)``.

    By night vegetation is warmer than the ground but far cooler than people and animals, so the
    band lies *between* the ground and the warm bodies: :func:`night_band` (``n_classes=3``: the
    frame sees the sky). An explicit ``threshold`` by night gives ``(threshold, max)``.

    A pixel is in the band when ``T1 <= value <= T2`` for a band starting at the frame minimum,
    else ``T1 < value <= T2`` (see :func:`in_band`).

    Parameters
    ----------
    thermal : (H, W) ndarray, thermal frame (0-255 scale or raw)
    time_of_day : "day" or "night"
    threshold : float, optional; the cool/warm split for two classes (default Otsu)
    n_classes : 2 or 3

    Returns
    -------
    (T1, T2) floats with T1 <= T2, in the frame's units.

    Raises
    ------
    ValueError
        ``time_of_day`` not "day" or "night", ``n_classes`` not 2 or 3, a frame with a single
        grey level (no explicit ``threshold``), or fewer than three grey levels for
        ``n_classes=3`` by day.
    """
    thermal = _as_image(thermal)
    if time_of_day not in ("day", "night"):
        raise ValueError(f"time_of_day must be 'day' or 'night' here, got {time_of_day!r}")
    if n_classes not in (2, 3):
        raise ValueError(f"n_classes must be 2 or 3, got {n_classes}")
    low, high = float(thermal.min()), float(thermal.max())
    if time_of_day == "night":
        if threshold is not None:
            return float(threshold), high
        return night_band(thermal, sees_sky=n_classes == 3)
    if n_classes == 3:
        return otsu_thresholds_3(thermal)
    split = otsu_threshold(thermal) if threshold is None else float(threshold)
    return low, split


def in_band(thermal: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    """Boolean (H, W) mask of the pixels inside a band ``(T1, T2)``.

    ``T1 < value <= T2``, and ``T1 <= value`` when ``T1`` is the frame's minimum (so the coldest
    pixels are not lost by day).
    """
    low, high = band
    lower = thermal >= low if low <= float(thermal.min()) else thermal > low
    return lower & (thermal <= high)


def region_grow(
    candidates: np.ndarray, seeds: np.ndarray, connectivity: Literal[4, 8] = 8
) -> np.ndarray:
    """Grow regions from seeds through connected candidate pixels.

    Equivalent to flood-filling every seed within the candidate mask, done in one pass of
    ``cv2.connectedComponents``: a candidate component is kept when it contains a seed.

    Parameters
    ----------
    candidates : (H, W) bool ndarray, pixels the regions may cover (e.g. in the thermal band)
    seeds : (H, W) bool ndarray, starting pixels; seeds outside ``candidates`` are ignored
    connectivity : 4 or 8

    Returns
    -------
    (H, W) bool ndarray, a subset of ``candidates``.

    Examples
    --------
    >>> band = np.array([[1, 1, 0, 1]], bool); seed = np.array([[0, 1, 0, 0]], bool)
    >>> region_grow(band, seed).astype(int).tolist()
    [[1, 1, 0, 0]]
    """
    candidates = np.asarray(candidates, dtype=bool)
    seeds = np.asarray(seeds, dtype=bool)
    if candidates.shape != seeds.shape or candidates.ndim != 2:
        raise ValueError(
            f"candidates {candidates.shape} and seeds {seeds.shape} must be (H, W) of one shape"
        )
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    n_labels, labels = cv2.connectedComponents(
        candidates.view(np.uint8), connectivity=connectivity, ltype=cv2.CV_32S
    )
    seeded = np.zeros(n_labels, dtype=bool)
    seeded[labels[seeds & candidates]] = True
    seeded[0] = False  # background label
    return seeded[labels]


def thermal_seeds(
    thermal: np.ndarray, band: tuple[float, float], time_of_day: TimeOfDay
) -> np.ndarray:
    """Seeds for region growing: band pixels beyond the band's mean temperature.

    By day the cooler half of the cool class (coldest, most surely vegetation), by night the
    warmer half of the warm class.

    Returns
    -------
    (H, W) bool ndarray.
    """
    inside = in_band(thermal, band)
    if not inside.any():
        return inside
    mean = float(thermal[inside].mean())
    return inside & ((thermal <= mean) if time_of_day == "day" else (thermal >= mean))


def thermal_region(
    thermal: np.ndarray,
    time_of_day: TimeOfDay = "day",
    *,
    threshold: float | None = None,
    seeds: np.ndarray | None = None,
    connectivity: Literal[4, 8] = 8,
    n_classes: Literal[2, 3] = 2,
) -> np.ndarray:
    """Vegetation region of a thermal frame: band (T1, T2), seeds, region growing.

    Parameters
    ----------
    thermal : (H, W) ndarray
    time_of_day : "day" (vegetation cooler) or "night" (vegetation warmer)
    threshold : float, optional; the cool/warm split (default Otsu)
    seeds : (H, W) bool ndarray, optional; default :func:`thermal_seeds`
    connectivity : 4 or 8
    n_classes : 2 or 3 (see :func:`vegetation_band`)

    Returns
    -------
    (H, W) bool ndarray: band pixels connected to a seed.
    """
    thermal = _as_image(thermal)
    band = vegetation_band(thermal, time_of_day, threshold, n_classes=n_classes)
    candidates = in_band(thermal, band)
    if seeds is None:
        seeds = thermal_seeds(thermal, band, time_of_day)
    return region_grow(candidates, seeds, connectivity)
