"""Sliding windows over a frame, and pooling per-window probabilities back to pixels.

NumPy only: the windowed-inference loop (:mod:`deepfusenet.runtime.windowed_inference`, run by
the robot runtime and the scene masks) and the labelling of training windows
(``scene_patches``) cut a frame the same way.
"""

from __future__ import annotations

import numpy as np


def window_origins(height: int, width: int, window: int, stride: int) -> np.ndarray:
    """Top-left corners of windows that cover a ``height x width`` frame.

    Windows step by ``stride``; a last window is added flush with the bottom / right edge so that
    every pixel is covered. A frame smaller than the window must be padded by the caller.

    Returns
    -------
    origins : (N, 2) int ndarray of (row, col).

    Raises
    ------
    ValueError
        Non-positive window/stride, or a frame smaller than one window.

    Examples
    --------
    >>> window_origins(4, 6, 4, 2).tolist()
    [[0, 0], [0, 2]]
    """
    if window <= 0 or stride <= 0:
        raise ValueError(f"window ({window}) and stride ({stride}) must be positive")
    if height < window or width < window:
        raise ValueError(
            f"frame {height}x{width} is smaller than the {window}x{window} window; "
            "pad or resize the frame, or choose a smaller window"
        )
    rows = list(range(0, height - window + 1, stride))
    cols = list(range(0, width - window + 1, stride))
    if rows[-1] != height - window:
        rows.append(height - window)
    if cols[-1] != width - window:
        cols.append(width - window)
    grid = np.array([(r, c) for r in rows for c in cols], dtype=np.int64)
    return grid


def extract_windows(image: np.ndarray, origins: np.ndarray, window: int) -> np.ndarray:
    """Cut windows out of a frame.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
    origins : (N, 2) int ndarray from :func:`window_origins`
    window : side in pixels

    Returns
    -------
    (N, window, window[, C]) ndarray, same dtype as ``image``.
    """
    return np.stack([image[r : r + window, c : c + window] for r, c in origins])


def pool_to_pixels(
    scores: np.ndarray, origins: np.ndarray, window: int, shape: tuple[int, int]
) -> np.ndarray:
    """Average per-window scores over the pixels each window covers.

    Parameters
    ----------
    scores : (N,) ndarray, e.g. each window's vegetation probability
    origins : (N, 2) int ndarray
    window : side in pixels
    shape : (H, W) of the frame

    Returns
    -------
    (H, W) float32 ndarray; pixels no window covers are NaN.
    """
    total = np.zeros(shape, dtype=np.float64)
    count = np.zeros(shape, dtype=np.float64)
    for score, (r, c) in zip(np.asarray(scores, dtype=np.float64), origins, strict=True):
        total[r : r + window, c : c + window] += score
        count[r : r + window, c : c + window] += 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        pooled = total / count
    return pooled.astype(np.float32)
