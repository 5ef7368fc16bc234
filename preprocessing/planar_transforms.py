"""Planar transforms between two frames: the four registration models, fitted and compared.

A transform is a (3, 3) float64 matrix acting on pixel coordinates ``(column, row, 1)``, OpenCV's
convention (pixel centres at integers). NumPy/OpenCV only.
"""

from __future__ import annotations

import cv2
import numpy as np

MODELS = ("translation", "similarity", "affine", "homography")
"""Registration models, from 2 to 8 degrees of freedom (similarity: rotation, one scale, shift)."""


def check_model(model: str) -> str:
    """Return ``model`` if it is one of :data:`MODELS`, else raise ValueError listing them."""
    if model not in MODELS:
        raise ValueError(f"unknown registration model {model!r}; choose from {', '.join(MODELS)}")
    return model


def frame_corners(shape: tuple[int, int]) -> np.ndarray:
    """(4, 2) float64 coordinates (x, y) of the corner pixels of a ``(H, W)`` frame."""
    height, width = shape
    return np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], float)


def apply_matrix(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) points mapped by a (3, 3) matrix (with the homogeneous division)."""
    points = np.asarray(points, float)
    mapped = np.c_[points, np.ones(len(points))] @ np.asarray(matrix, float).T
    return mapped[:, :2] / mapped[:, 2:3]


def mean_corner_error(
    estimate: np.ndarray, truth: np.ndarray, frame_shape: tuple[int, int]
) -> float:
    """Mean distance (target pixels) between where two matrices put a frame's four corners.

    Examples
    --------
    >>> shifted = np.array([[1.0, 0, 3], [0, 1, 4], [0, 0, 1]])
    >>> mean_corner_error(np.eye(3), shifted, (8, 8))
    5.0
    """
    corners = frame_corners(frame_shape)
    gap = apply_matrix(estimate, corners) - apply_matrix(truth, corners)
    return float(np.mean(np.hypot(gap[:, 0], gap[:, 1])))


def fit_model(source: np.ndarray, target: np.ndarray, model: str) -> np.ndarray:
    """The least-squares ``model`` transform taking ``source`` points to ``target``.

    Parameters
    ----------
    source, target : (N, 2) ndarrays of matching points (N >= 1 translation, 2 similarity,
        3 affine, 4 homography)
    model : one of :data:`MODELS`

    Returns
    -------
    (3, 3) float64 matrix.

    Examples
    --------
    >>> square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    >>> (fit_model(square, square * 2 + 5, "similarity").round(6) + 0.0).tolist()
    [[2.0, 0.0, 5.0], [0.0, 2.0, 5.0], [0.0, 0.0, 1.0]]
    """
    check_model(model)
    source, target = np.asarray(source, float), np.asarray(target, float)
    if model == "translation":
        shift = np.mean(target - source, axis=0)
        return np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]], [0.0, 0.0, 1.0]])
    if model == "homography":
        matrix, _ = cv2.findHomography(source, target, 0)
        return matrix / matrix[2, 2]
    x, y, ones, zeros = source[:, 0], source[:, 1], np.ones(len(source)), np.zeros(len(source))
    if model == "affine":
        design = np.zeros((2 * len(source), 6))
        design[0::2, 0:3] = np.c_[x, y, ones]
        design[1::2, 3:6] = np.c_[x, y, ones]
        params = np.linalg.lstsq(design, target.reshape(-1), rcond=None)[0]
        return np.vstack([params.reshape(2, 3), (0.0, 0.0, 1.0)])
    # similarity: x' = a x - b y + tx, y' = b x + a y + ty
    design = np.empty((2 * len(source), 4))
    design[0::2] = np.c_[x, -y, ones, zeros]
    design[1::2] = np.c_[y, x, zeros, ones]
    a, b, tx, ty = np.linalg.lstsq(design, target.reshape(-1), rcond=None)[0]
    return np.array([[a, -b, tx], [b, a, ty], [0.0, 0.0, 1.0]])


def nearest_model(matrix: np.ndarray, model: str, frame_shape: tuple[int, int]) -> np.ndarray:
    """The ``model`` transform nearest ``matrix`` on a ``(H, W)`` frame's corners (least squares).

    ECC has no similarity motion, so a similarity is estimated as an affine and projected here.
    """
    corners = frame_corners(frame_shape)
    return fit_model(corners, apply_matrix(matrix, corners), model)


def pixel_scaling(from_shape: tuple[int, int], to_shape: tuple[int, int]) -> np.ndarray:
    """(3, 3) map from a frame's pixel coordinates to those of its ``cv2.resize`` copy.

    >>> pixel_scaling((2, 2), (4, 4)).tolist()
    [[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]]
    """
    sx, sy = to_shape[1] / from_shape[1], to_shape[0] / from_shape[0]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def rescaled(matrix: np.ndarray, from_scaling: np.ndarray, to_scaling: np.ndarray) -> np.ndarray:
    """``matrix`` between two frames, re-expressed between their resized copies.

    ``from_scaling`` / ``to_scaling`` are :func:`pixel_scaling` of the source and target frames.
    """
    return to_scaling @ matrix @ np.linalg.inv(from_scaling)
