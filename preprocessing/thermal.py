"""Thermal regions: histogram, Otsu and triangle thresholds, the vegetation thermal band
(T1, T2), day/night polarity, and region growing from seeds inside the band.

Physics (dissertation, chapter 3.2): in long-wave infrared, vegetation transpires and has a low
heat capacity, so by day it is cooler than sun-heated pavement, soil and walls (darker in the
frame), and by night it is warmer than ground that radiates to a clear sky (brighter).

Thresholds are scalars in the units of the input (the 0-255 scale of
``preprocessing.image_io.read_thermal`` for frames read by the kit); a pixel belongs to the upper
class when ``value > threshold``. Each threshold function (:func:`threshold_otsu`,
:func:`threshold_multiotsu`, :func:`threshold_triangle`, :func:`night_band`) takes a frame
(``image``) or a histogram already computed (``hist=`` with its ``edges=``), as scikit-image's
``threshold_otsu(image=None, nbins=256, *, hist=None)``, and returns scalars: the caller compares.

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


def _counts_and_edges(
    image: np.ndarray | None, edges: np.ndarray | None, hist: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """The histogram a threshold function works on: of ``image``, or ``hist`` with its ``edges``."""
    if (image is None) == (hist is None):
        raise TypeError("pass either image= or hist= (with edges=), not both and not neither")
    if hist is None:
        return histogram(image, edges)
    if edges is None:
        raise ValueError("hist= needs its bin edges: pass edges=, a (B + 1,) ascending array")
    counts = np.asarray(hist)
    edges = np.asarray(edges, dtype=np.float64)
    if counts.ndim != 1 or edges.shape != (counts.size + 1,):
        raise ValueError(
            f"hist must be (B,) counts and edges (B + 1,), got hist {counts.shape} and edges "
            f"{edges.shape}"
        )
    return counts, edges


def threshold_otsu(
    image: np.ndarray | None = None,
    *,
    edges: np.ndarray | None = None,
    hist: np.ndarray | None = None,
) -> float:
    """Otsu's threshold: the exact minimum of the within-class variance over the histogram.

    Parameters
    ----------
    image : (H, W) ndarray, optional
        The frame (uint8: one bin per grey level; else 256 bins over its range). Give either
        ``image`` or ``hist``.
    edges : (B + 1,) ndarray, optional
        Bin edges, ascending; default :func:`histogram_edges` of ``image``. Required with ``hist``.
    hist : (B,) ndarray, optional
        A histogram already computed (counts per bin of ``edges``), e.g. by :func:`histogram`.

    Returns
    -------
    float
        The edge between the two classes, in the units of the edges; upper class =
        ``image > threshold``. For uint8 this is ``t + 0.5`` where ``t`` is OpenCV's
        ``THRESH_OTSU`` value.

    Raises
    ------
    TypeError
        Both or neither of ``image`` and ``hist``.
    ValueError
        A constant frame (no split exists), ``hist`` without ``edges`` or of another length.

    References
    ----------
    Otsu (1979), doi:10.1109/TSMC.1979.4310076; dissertation eq. 21-22.

    Examples
    --------
    >>> threshold_otsu(np.array([[10, 10, 200, 200]], np.uint8))
    10.5
    >>> threshold_otsu(hist=np.array([2, 0, 2]), edges=np.array([0.0, 1.0, 2.0, 3.0]))
    1.0
    """
    counts, edges = _counts_and_edges(image, edges, hist)
    centres = 0.5 * (edges[:-1] + edges[1:])
    within = within_class_variance(counts, centres)
    if not np.isfinite(within).any():
        raise ValueError("the frame has a single grey level; no threshold separates two classes")
    k = int(np.argmin(within))  # first minimum, as OpenCV's THRESH_OTSU
    return float(edges[k + 1])


def threshold_multiotsu(
    image: np.ndarray | None = None,
    *,
    classes: int = 3,
    edges: np.ndarray | None = None,
    hist: np.ndarray | None = None,
) -> tuple[float, ...]:
    """Exact multi-level Otsu thresholds, by dynamic programming.

    Maximises the between-class variance ``sum_c w_c mu_c^2`` (equivalently minimises the
    within-class variance of eq. 21-22 extended to ``classes`` classes) over every split of the
    bins into ``classes`` contiguous classes, each holding at least one occupied bin. The
    criterion is a sum over classes, so the best split of bins ``[0, j)`` into ``k`` classes
    extends a best split of ``[0, i)`` into ``k - 1``: O(classes B^2) for B bins instead of
    O(B^(classes - 1)). (For three classes this is also faster than scoring every pair of splits
    at once, which the kit did before; the answers are the same.)

    Parameters
    ----------
    image : (H, W) ndarray, optional
        The frame. Give either ``image`` or ``hist``.
    classes : int, default 3
        Number of classes, >= 2.
    edges : (B + 1,) ndarray, optional
        Bin edges, ascending; default :func:`histogram_edges` of ``image``. Required with ``hist``.
    hist : (B,) ndarray, optional
        A histogram already computed (counts per bin of ``edges``).

    Returns
    -------
    tuple of ``classes - 1`` ascending floats
        Bin edges ``t_1 < ... < t_(classes-1)``: class ``c`` is ``t_c < x <= t_(c+1)``.

    Raises
    ------
    TypeError
        Both or neither of ``image`` and ``hist``.
    ValueError
        ``classes < 2``, fewer occupied grey levels than classes, ``hist`` without ``edges``.

    References
    ----------
    Liao, Chen & Chung (2001), "A fast algorithm for multilevel thresholding", J. Inf. Sci. Eng.

    Examples
    --------
    >>> threshold_multiotsu(np.array([[10, 10, 100, 100, 200, 200]], np.uint8))
    (10.5, 100.5)
    """
    counts, edges = _counts_and_edges(image, edges, hist)
    if classes < 2:
        raise ValueError(f"classes must be >= 2, got {classes}")
    occupied_levels = np.count_nonzero(counts)
    if occupied_levels < classes:
        raise ValueError(
            f"the histogram has only {occupied_levels} occupied grey levels (fewer than {classes} "
            f"grey levels), so {classes} classes cannot be separated"
        )
    p = counts / counts.sum()
    v = 0.5 * (edges[:-1] + edges[1:])
    v = v - np.dot(p, v)
    mass = np.concatenate([[0.0], np.cumsum(p)])  # mass[k] = mass of bins < k
    moment = np.concatenate([[0.0], np.cumsum(p * v)])
    occupied = np.concatenate([[0], np.cumsum(counts > 0)])
    # cost[i, j] = w mu^2 of the class of bins [i, j); -inf when it holds no occupied bin.
    squared = moment[None, :] - moment[:, None]
    squared *= squared
    cost = np.full(squared.shape, -np.inf)
    holds_a_level = occupied[None, :] > occupied[:, None]
    np.divide(squared, mass[None, :] - mass[:, None], out=cost, where=holds_a_level)
    best = cost[0]  # best[j]: best one-class split of bins [0, j)
    choices = []
    for _ in range(classes - 2):
        total = best[:, None] + cost  # [i, j]: best split of [0, i), then the class [i, j)
        choice = np.argmax(total, axis=0)
        best = total[choice, np.arange(total.shape[1])]
        choices.append(choice)
    # The last class ends at the last bin: only that column of the last step is needed.
    end = int(np.argmax(best + cost[:, -1]))
    boundaries = [end]
    for choice in reversed(choices):
        end = int(choice[end])
        boundaries.append(end)
    return tuple(float(edges[k]) for k in reversed(boundaries))


def threshold_triangle(
    image: np.ndarray | None = None,
    *,
    edges: np.ndarray | None = None,
    hist: np.ndarray | None = None,
) -> float:
    """The triangle threshold (Zack et al. 1977), as OpenCV's ``THRESH_TRIANGLE``.

    Suited to a histogram with one dominant peak and a long tail (a small warm or cool object on
    a uniform background): the threshold is the bin farthest from the line joining the peak to
    the far end of the longer tail. The histogram is flipped when the tail lies below the peak.
    Same steps as OpenCV's ``getThreshVal_Triangle_8u``, on any histogram.

    Parameters
    ----------
    image : (H, W) ndarray, optional
        The frame (uint8: one bin per grey level, the answer is OpenCV's; else 256 bins over its
        range). Give either ``image`` or ``hist``.
    edges : (B + 1,) ndarray, optional
        Bin edges, ascending; default :func:`histogram_edges` of ``image``. Required with ``hist``.
    hist : (B,) ndarray, optional
        A histogram already computed (counts per bin of ``edges``).

    Returns
    -------
    float
        A bin edge, in the units of the edges; upper class = ``image > threshold``. For uint8
        this is ``t + 0.5`` where ``t`` is OpenCV's ``THRESH_TRIANGLE`` value.

    Raises
    ------
    TypeError
        Both or neither of ``image`` and ``hist``.
    ValueError
        An empty histogram, ``hist`` without ``edges``.

    References
    ----------
    Zack, Rogers & Latt (1977), doi:10.1177/25.7.70454; dissertation p. 3246 (Fig. 18-20).

    Examples
    --------
    >>> threshold_triangle(hist=np.array([0, 9, 3, 2, 1, 0]), edges=np.arange(7.0))
    4.0
    """
    counts, edges = _counts_and_edges(image, edges, hist)
    h = np.asarray(counts, dtype=np.int64)
    n_bins = h.size
    occupied = np.flatnonzero(h)
    if occupied.size == 0:
        raise ValueError("the histogram is empty; no threshold exists")
    left = max(int(occupied[0]) - 1, 0)
    right = int(occupied[-1])
    if right < n_bins - 1:
        right += 1
    peak = int(np.argmax(h))  # first maximum
    flipped = peak - left < right - peak
    if flipped:
        h = h[::-1]
        left, peak = n_bins - 1 - right, n_bins - 1 - peak
    # Distance to the line from (left, 0) to (peak, h[peak]), up to a positive constant.
    bins = np.arange(left + 1, peak + 1)
    distance = h[peak] * bins + (left - peak) * h[bins]
    level = left
    if distance.size and distance.max() > 0:
        level = int(bins[np.argmax(distance)])
    level -= 1
    if flipped:
        level = n_bins - 1 - level
    return float(edges[min(max(level + 1, 0), n_bins)])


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


NIGHT_CLASSES_WITH_SKY = 5
"""Thermal classes of a night frame that sees the sky (see :func:`night_band`)."""
NIGHT_CLASSES_GROUND = 3
"""Thermal classes of a night frame of the ground alone (see :func:`night_band`)."""


def night_band(
    image: np.ndarray | None = None,
    *,
    sees_sky: bool = True,
    edges: np.ndarray | None = None,
    hist: np.ndarray | None = None,
    high: float | None = None,
) -> tuple[float, float]:
    """The night vegetation band ``(T1, T2)``: warmer than the ground, cooler than warm bodies.

    By night the ground and the built surfaces radiate to the clear sky and cool down, vegetation
    (water-rich, with a large heat capacity per area of leaf) stays slightly warmer, and people
    and animals (about 25-37 C at the surface) are far warmer than both. So vegetation is the
    class *just below the warmest* of an exact multi-level Otsu split
    (:func:`threshold_multiotsu`), never the warmest class: the two-class rule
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
    image : (H, W) ndarray, optional
        The night frame. Give either ``image`` or ``hist``.
    sees_sky : bool, default True
        The frame sees the sky (five classes) or the ground alone (three).
    edges : (B + 1,) ndarray, optional
        Bin edges, ascending; default :func:`histogram_edges` of ``image``. Required with ``hist``.
    hist : (B,) ndarray, optional
        The frame's histogram already computed (counts per bin of ``edges``).
    high : float, optional
        The frame's maximum, the band's upper end when there are fewer occupied bins than
        classes; default ``image.max()``. Required with ``hist``.

    Returns
    -------
    (T1, T2) floats, T1 < T2: vegetation is ``T1 < value <= T2``.

    Raises
    ------
    TypeError
        Both or neither of ``image`` and ``hist``.
    ValueError
        A frame with a single grey level; ``hist`` without ``edges`` or ``high``.

    Examples
    --------
    >>> night_band(np.array([[100, 100, 150, 150]], np.uint8))
    (100.5, 150.0)
    """
    if image is not None:
        image = _as_image(image)
        high = float(image.max())
    elif high is None:
        raise ValueError("night_band(hist=...) needs high=, the frame's maximum")
    counts, edges = _counts_and_edges(image, edges, hist)
    n_classes = NIGHT_CLASSES_WITH_SKY if sees_sky else NIGHT_CLASSES_GROUND
    if np.count_nonzero(counts) < n_classes:
        return threshold_otsu(hist=counts, edges=edges), float(high)
    thresholds = threshold_multiotsu(hist=counts, edges=edges, classes=n_classes)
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
        return threshold_multiotsu(thermal, classes=3)
    split = threshold_otsu(thermal) if threshold is None else float(threshold)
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
