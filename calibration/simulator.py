"""A simulated low-resolution omnidirectional far-infrared camera looking at calibration boards.

The camera follows the Mei model with known parameters (:data:`IR_CAMERA`: 640 x 512 pixels,
the size of common uncooled thermal cores, ``xi = 0.85``, the principal point 14 and 22 px off
the image centre, as real mirrors are mounted): boards placed around it at many
azimuths and elevations appear in a ring ("donut") of the image. Observations are degraded the
way IR boards are:

- corner localisation noise: Gaussian, ``sigma = sqrt(noise_px^2 + (BLUR_TO_NOISE * blur_px)^2)``
  per axis (a blurred thermal board edge localises worse; ``BLUR_TO_NOISE`` is a modelling
  choice, not a measurement);
- partial occlusion by the camera's support bars: radial strips of the image at fixed azimuths
  (:data:`SUPPORT_BARS`); corners inside a strip are not observed;
- :func:`render_view` draws the board as a blurred, noisy 8-bit thermal frame (warm and cold
  squares, dark bars) for corner-detection tests.

The dissertation's board sets are :data:`THESIS_SETS`: sparse 10, moderate 25, dense 47 boards.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.corner_set import CornerSet
from calibration.detection import board_points
from calibration.mei import (
    MeiCamera,
    project_points,
    rodrigues,
    rotation_to_rvec,
    unproject_points,
)

#: Known camera of the simulation: 640 x 512 thermal core behind a mirror.
IR_CAMERA = MeiCamera(
    K=np.array([[185.0, 0.0, 334.0], [0.0, 187.0, 278.0], [0.0, 0.0, 1.0]]),
    xi=0.85,
    D=np.array([-0.12, 0.03, 0.002, -0.001]),
)
IR_IMAGE_SIZE = (640, 512)
#: Board sets of the dissertation (number of board positions).
THESIS_SETS = {"sparse": 10, "moderate": 25, "dense": 47}
#: Support bars: (image azimuth in degrees, half-width in degrees) of each radial strip.
SUPPORT_BARS = ((90.0, 4.0), (210.0, 4.0), (330.0, 4.0))
#: Extra corner noise (pixels, per axis) per pixel of blur (modelling choice, see module doc).
BLUR_TO_NOISE = 0.15


@dataclass
class Simulation:
    """Attributes
    ----------
    corners : the observed (noisy, partly occluded) corners of every board
    camera : the true intrinsics
    rvecs, tvecs : (V, 3) true board -> camera poses
    n_occluded : (V,) corners hidden by the support bars in each view
    """

    corners: CornerSet
    camera: MeiCamera
    rvecs: np.ndarray
    tvecs: np.ndarray
    n_occluded: np.ndarray


def occluded_by_bars(
    image_points: np.ndarray, center: tuple[float, float], bars=SUPPORT_BARS
) -> np.ndarray:
    """(N,) bool: the pixel lies in one of the support bars' radial strips."""
    p = np.asarray(image_points, dtype=np.float64)
    azimuth = np.degrees(np.arctan2(p[:, 1] - center[1], p[:, 0] - center[0])) % 360.0
    hidden = np.zeros(len(p), dtype=bool)
    for angle, half_width in bars:
        diff = (azimuth - angle + 180.0) % 360.0 - 180.0
        hidden |= np.abs(diff) <= half_width
    return hidden


def _random_pose(rng, board, polar_range, distance_range, max_tilt_deg):
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    polar = np.radians(rng.uniform(*polar_range))
    direction = np.array(
        [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)]
    )
    centre = direction * rng.uniform(*distance_range)
    # board normal faces the camera, tilted at random
    normal = -direction
    tilt_axis = np.cross(normal, rng.normal(size=3))
    tilt_axis /= np.linalg.norm(tilt_axis)
    normal = rodrigues(tilt_axis * np.radians(rng.uniform(0.0, max_tilt_deg))) @ normal
    x_axis = np.cross(normal, [0.0, 0.0, 1.0])
    x_axis /= np.linalg.norm(x_axis)
    x_axis = rodrigues(normal * rng.uniform(-np.pi, np.pi)) @ x_axis
    y_axis = np.cross(normal, x_axis)
    R = np.stack([x_axis, y_axis, normal], axis=1)
    board_centre = (board.max(axis=0) + board.min(axis=0)) / 2.0
    return rotation_to_rvec(R), centre - R @ board_centre


def simulate_views(
    n_boards: int,
    *,
    camera: MeiCamera = IR_CAMERA,
    image_size: tuple[int, int] = IR_IMAGE_SIZE,
    board_size: tuple[int, int] = (6, 9),
    square: float = 0.1,
    noise_px: float = 0.2,
    blur_px: float = 0.0,
    support_bars=SUPPORT_BARS,
    polar_range_deg: tuple[float, float] = (40.0, 85.0),
    distance_range: tuple[float, float] = (0.8, 1.5),
    max_tilt_deg: float = 30.0,
    min_visible_fraction: float = 0.5,
    seed: int = 0,
) -> Simulation:
    """Boards at random poses around the camera, seen with noise, blur and occlusion.

    Parameters
    ----------
    n_boards : number of board positions (see :data:`THESIS_SETS`)
    board_size : (cols, rows) inner corners; square : their spacing, metres
    noise_px, blur_px : corner noise and blur (see module docstring), pixels
    support_bars : occluding strips (azimuth, half-width in degrees); () for none
    polar_range_deg : angle of the board centres from the mirror axis, degrees
    distance_range : distance of the board centres, metres
    max_tilt_deg : largest tilt of a board away from facing the camera
    min_visible_fraction : boards with fewer unoccluded corners are redrawn

    Returns
    -------
    Simulation
    """
    if n_boards < 1:
        raise ValueError(f"n_boards must be at least 1, got {n_boards}")
    rng = np.random.default_rng(seed)
    board = board_points(board_size, square)
    sigma = float(np.hypot(noise_px, BLUR_TO_NOISE * blur_px))
    center = (camera.K[0, 2], camera.K[1, 2])
    obj, img, rvecs, tvecs, n_occluded = [], [], [], [], []
    tries = 0
    while len(img) < n_boards:
        tries += 1
        if tries > 100 * n_boards:
            raise RuntimeError("could not place the boards inside the image; widen the ranges")
        rvec, tvec = _random_pose(rng, board, polar_range_deg, distance_range, max_tilt_deg)
        proj, valid = project_points(camera, board @ rodrigues(rvec).T + tvec)
        inside = (
            valid
            & (proj[:, 0] >= 2)
            & (proj[:, 0] <= image_size[0] - 3)
            & (proj[:, 1] >= 2)
            & (proj[:, 1] <= image_size[1] - 3)
        )
        if not np.all(inside):
            continue
        hidden = (
            occluded_by_bars(proj, center, support_bars)
            if support_bars
            else np.zeros(len(proj), bool)
        )
        if np.mean(~hidden) < min_visible_fraction:
            continue
        noisy = proj + rng.normal(scale=sigma, size=proj.shape)
        obj.append(board[~hidden])
        img.append(noisy[~hidden])
        rvecs.append(rvec)
        tvecs.append(tvec)
        n_occluded.append(int(hidden.sum()))
    corners = CornerSet(
        object_points=obj,
        image_points=img,
        image_size=image_size,
        names=[f"board_{i:02d}" for i in range(n_boards)],
        board_size=board_size,
    )
    return Simulation(corners, camera, np.array(rvecs), np.array(tvecs), np.array(n_occluded))


def render_view(
    rvec: np.ndarray,
    tvec: np.ndarray,
    *,
    camera: MeiCamera = IR_CAMERA,
    image_size: tuple[int, int] = IR_IMAGE_SIZE,
    board_size: tuple[int, int] = (6, 9),
    square: float = 0.1,
    blur_px: float = 1.5,
    noise_level: float = 4.0,
    support_bars=SUPPORT_BARS,
    seed: int = 0,
) -> np.ndarray:
    """An 8-bit thermal frame of one board (warm / cold squares on a mid-grey background).

    The board has ``cols + 1`` x ``rows + 1`` squares, so its inner corners are those of
    :func:`board_points`. Each pixel is lifted to its ray and intersected with the board plane.

    Returns
    -------
    (H, W) uint8 ndarray
    """
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays, valid = unproject_points(camera, np.stack([u, v], -1))
    R = rodrigues(np.asarray(rvec, dtype=np.float64))
    t = np.asarray(tvec, dtype=np.float64)
    normal = R[:, 2]
    along = np.where(valid, rays @ normal, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (normal @ t) / along
    hit = valid & (depth > 0)
    points = np.where(hit[..., None], rays * depth[..., None], 0.0)
    local = (points - t) @ R  # board frame
    cols, rows = board_size
    i = np.floor(local[..., 0] / square) + 1
    j = np.floor(local[..., 1] / square) + 1
    on_board = hit & (i >= 0) & (i <= cols) & (j >= 0) & (j <= rows)
    image = np.full((h, w), 110.0)
    warm = ((i + j) % 2 == 0) & on_board
    image[on_board] = 40.0
    image[warm] = 210.0
    if support_bars:
        pixels = np.stack([u.ravel(), v.ravel()], -1)
        hidden = occluded_by_bars(pixels, (camera.K[0, 2], camera.K[1, 2]), support_bars)
        image[hidden.reshape(h, w)] = 20.0
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    image += np.random.default_rng(seed).normal(scale=noise_level, size=image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)
