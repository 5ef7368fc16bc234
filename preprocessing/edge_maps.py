"""Edge maps that two spectra share, unchanged by a polarity flip.

Visual and thermal (or near-IR) intensities are not related by a monotone function, and thermal
polarity flips between day and night (vegetation cooler than the ground by day, warmer by night),
so registration compares where intensity *changes*, not what it is. Two maps, both the same for
``I`` and ``255 - I``:

- :func:`gradient_magnitude`: ``sqrt(|grad(G_sigma * I)|)``, one channel (phase correlation and
  the coarse ECC levels); the square root keeps the strong edges of one spectrum from swamping
  the weaker ones the other shares;
- :func:`orientation_edges`: three channels, that magnitude and the edge's doubled-angle
  orientation ``(cos 2 theta, sin 2 theta)`` weighted by it (a gradient and its negative have one
  doubled angle). Matching orientation as well as strength keeps texture (grass blades, leaves,
  sensor noise: strong but randomly oriented gradients the other spectrum lacks) from pulling
  the estimate: on the plants18 generator's scenes it cuts the finest level's error by half
  or more.

Both are scaled to zero mean and unit variance (what ECC and phase correlation compare).

NumPy/OpenCV only.
"""

from __future__ import annotations

import cv2
import numpy as np

DEFAULT_SIGMA_PX = 1.0
FLAT_SPREAD = 1e-3
"""A map spread less than this (sqrt of grey levels per pixel) is rounding noise: a flat frame."""


def to_grey(image: np.ndarray, name: str = "image") -> np.ndarray:
    """(H, W) or (H, W, 3) RGB image, any numeric dtype -> (H, W) float32 grey, same scale.

    Raises
    ------
    ValueError
        Another shape, too small a frame (< 16 px a side), or NaN / inf values.
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(np.ascontiguousarray(image[:, :, :3]).astype(np.float32),
                             cv2.COLOR_RGB2GRAY)  # fmt: skip
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2:
        raise ValueError(f"{name} must be (H, W) grey or (H, W, 3) RGB, got shape {image.shape}")
    if min(image.shape) < 16:
        raise ValueError(
            f"{name} is {image.shape[1]}x{image.shape[0]} px; registration needs >= 16 px a side"
        )
    grey = image.astype(np.float32, copy=False)
    if not np.all(np.isfinite(grey)):
        raise ValueError(f"{name} holds NaN or inf values")
    return grey


def _gradients(grey: np.ndarray, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    smooth = cv2.GaussianBlur(grey, (0, 0), sigmaX=sigma_px, borderType=cv2.BORDER_REPLICATE)
    dx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    dy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    return dx, dy


def gradient_magnitude(grey: np.ndarray, sigma_px: float = DEFAULT_SIGMA_PX) -> np.ndarray:
    """Polarity-free edge map of a grey frame.

    Parameters
    ----------
    grey : (H, W) float32 ndarray (:func:`to_grey`)
    sigma_px : Gaussian smoothing before differentiation, pixels (> 0)

    Returns
    -------
    (H, W) float32 ndarray: ``sqrt(|grad|)`` with zero mean and unit standard deviation (all
    zeros for a flat frame).

    Examples
    --------
    >>> ramp = np.tile(np.arange(32, dtype=np.float32), (32, 1)); ramp[:, 16:] += 50
    >>> bool(np.allclose(gradient_magnitude(ramp), gradient_magnitude(255 - ramp), atol=1e-5))
    True
    """
    dx, dy = _gradients(grey, sigma_px)
    edges = np.sqrt(cv2.magnitude(dx, dy))
    mean, std = cv2.meanStdDev(edges)
    if std[0, 0] <= FLAT_SPREAD:
        return np.zeros_like(edges)
    return (edges - np.float32(mean[0, 0])) / np.float32(std[0, 0])


def orientation_edges(grey: np.ndarray, sigma_px: float = DEFAULT_SIGMA_PX) -> np.ndarray:
    """Polarity-free edge strength and orientation of a grey frame, for multi-channel ECC.

    Parameters
    ----------
    grey : (H, W) float32 ndarray (:func:`to_grey`)
    sigma_px : Gaussian smoothing before differentiation, pixels (> 0)

    Returns
    -------
    (H, W, 3) float32 ndarray: ``w = sqrt(|grad|)``, ``w cos 2 theta``, ``w sin 2 theta``
    (``theta`` the gradient's direction), each channel minus its mean, all divided by one
    common standard deviation (all zeros for a flat frame).

    Examples
    --------
    >>> ramp = np.tile(np.arange(32, dtype=np.float32), (32, 1)); ramp[:, 16:] += 50
    >>> bool(np.allclose(orientation_edges(ramp), orientation_edges(255 - ramp), atol=1e-5))
    True
    """
    dx, dy = _gradients(grey, sigma_px)
    squared = dx * dx + dy * dy
    weight = np.sqrt(np.sqrt(squared))
    inverse = np.where(squared > 1e-12, weight / np.maximum(squared, 1e-12), 0.0).astype(np.float32)
    edges = cv2.merge([weight, (dx * dx - dy * dy) * inverse, 2.0 * dx * dy * inverse])
    means = np.asarray(cv2.mean(edges)[:3], np.float32)
    edges = edges - means
    spread = float(np.sqrt(np.mean(np.square(edges, dtype=np.float32))))
    return edges / np.float32(spread) if spread > FLAT_SPREAD else np.zeros_like(edges)
