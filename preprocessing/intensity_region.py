"""Seeded region growing by intensity distance (IR_Region.m, dissertation A.8).

The thesis's IR_Region.m (line ~7933-7993) picks a random pixel whose grey level lies strictly
inside the thermal band ``(T1, T2)`` as the seed and calls the File Exchange ``regiongrowing``
with a maximum distance of 30 grey levels: starting from the seed, the 4-connected neighbour whose
value is closest to the *running mean of the region* joins it, one pixel at a time, until the
closest neighbour is 30 or more grey levels from that mean. Unlike the kit's
:func:`preprocessing.thermal.region_grow` (every band pixel connected to a seed, one pass of
connected components) the region can leave the band and is bounded by the intensity distance to
its own mean, and it grows from one seed only.

Our implementation keeps the frontier in one bucket per grey level, so each step looks at the
levels within ``max_distance`` of the mean only (the listing's loop searches the whole frontier
list); frames are taken as grey levels 0-255 (rounded, as the 8-bit JPEGs the listing reads).
Ties (two frontier levels equally close to the mean) go to the lower level, and within one level to
the pixel reached last. The running mean is the exact mean of the region's pixels (the File
Exchange code's update ``(mean * n + v) / (n + 1)`` after incrementing ``n`` weights it slightly
off; we do not reproduce that).

NumPy only (a Python loop over the pixels that join the region).
"""

from __future__ import annotations

import math

import numpy as np

THESIS_MAX_DISTANCE = 30.0
"""IR_Region.m's ``regiongrowing(I, x1, y1, 30)`` (line ~7989), in grey levels."""


def _grey_levels(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 2 or image.size == 0:
        raise ValueError(f"image must be a non-empty (H, W) frame, got shape {image.shape}")
    if image.dtype == np.uint8:
        return image
    if not (np.issubdtype(image.dtype, np.integer) or np.issubdtype(image.dtype, np.floating)):
        raise TypeError(f"image has dtype {image.dtype}; expected an integer or float frame")
    if not np.isfinite(image).all():
        raise ValueError("image contains NaN or inf values")
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def grow_by_intensity(
    image: np.ndarray, seed: tuple[int, int], max_distance: float = THESIS_MAX_DISTANCE
) -> np.ndarray:
    """Grow a 4-connected region from ``seed`` while the closest neighbour is near its mean.

    Parameters
    ----------
    image : (H, W) ndarray, grey levels 0-255 (uint8, or numbers rounded to integers)
    seed : (row, column) of the starting pixel
    max_distance : float > 0, grey levels; a neighbour joins while ``|v - mean| < max_distance``

    Returns
    -------
    (H, W) bool ndarray, the region (always holds the seed).

    Raises
    ------
    ValueError
        A seed outside the frame, ``max_distance <= 0`` or a frame that is not (H, W).

    Examples
    --------
    >>> frame = np.array([[10, 12, 80], [11, 90, 85]], np.uint8)
    >>> grow_by_intensity(frame, (0, 0), 30).astype(int).tolist()
    [[1, 1, 0], [1, 0, 0]]
    """
    levels = _grey_levels(image)
    height, width = levels.shape
    row, column = int(seed[0]), int(seed[1])
    if not (0 <= row < height and 0 <= column < width):
        raise ValueError(f"seed {tuple(seed)} lies outside the {height} x {width} frame")
    if not max_distance > 0:
        raise ValueError(f"max_distance must be > 0, got {max_distance}")
    flat = levels.ravel().tolist()
    state = bytearray(height * width)  # 0 unseen, 1 frontier, 2 region
    buckets: list[list[int]] = [[] for _ in range(256)]
    current = row * width + column
    state[current] = 2
    total, size = flat[current], 1
    while True:
        r, c = divmod(current, width)
        for neighbour, inside in (
            (current - width, r > 0),
            (current + width, r < height - 1),
            (current - 1, c > 0),
            (current + 1, c < width - 1),
        ):
            if inside and not state[neighbour]:
                state[neighbour] = 1
                buckets[flat[neighbour]].append(neighbour)
        mean = total / size
        # The nearest non-empty level below and above the mean, within max_distance.
        best = None
        below, above = math.floor(mean), math.floor(mean) + 1
        while below >= 0 and mean - below < max_distance and not buckets[below]:
            below -= 1
        while above <= 255 and above - mean < max_distance and not buckets[above]:
            above += 1
        if below >= 0 and mean - below < max_distance and buckets[below]:
            best = below
        if above <= 255 and above - mean < max_distance and buckets[above]:
            if best is None or above - mean < mean - best:
                best = above
        if best is None:
            break
        current = buckets[best].pop()
        state[current] = 2
        total += best
        size += 1
    return np.frombuffer(bytes(state), np.uint8).reshape(height, width) == 2


def random_seed_in_band(
    image: np.ndarray, band: tuple[float, float], rng: np.random.Generator | int | None = 0
) -> tuple[int, int]:
    """IR_Region.m's seed: a pixel drawn at random among those with ``T1 < value < T2``.

    Parameters
    ----------
    image : (H, W) ndarray
    band : (T1, T2), strict on both ends as the listing's test ``v > T1 and v < T2``
    rng : Generator, int or None; the same seed draws the same pixel

    Returns
    -------
    (row, column).

    Raises
    ------
    ValueError
        No pixel inside the band (the listing would loop forever).
    """
    levels = _grey_levels(image)
    low, high = float(band[0]), float(band[1])
    inside = np.flatnonzero((levels > low) & (levels < high))
    if inside.size == 0:
        raise ValueError(f"no pixel lies strictly inside the band ({low}, {high}); no seed exists")
    pick = int(inside[np.random.default_rng(rng).integers(inside.size)])
    return divmod(pick, levels.shape[1])


def ir_region_thesis(
    image: np.ndarray,
    band: tuple[float, float],
    *,
    max_distance: float = THESIS_MAX_DISTANCE,
    rng: np.random.Generator | int | None = 0,
) -> np.ndarray:
    """IR_Region.m: a random seed inside the band, then :func:`grow_by_intensity`.

    Parameters
    ----------
    image : (H, W) IR frame, grey levels 0-255
    band : (T1, T2), the vegetation thermal band
    max_distance : float, grey levels (30)
    rng : seed of the seed pixel's draw

    Returns
    -------
    (H, W) bool ndarray.
    """
    return grow_by_intensity(image, random_seed_in_band(image, band, rng), max_distance)
