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

Two presets (:data:`PRESETS`, :func:`simulate_preset`, ``python -m calibration.simulator
--preset NAME``): ``default``, the camera above, and ``thesis``, the dissertation's rig as far as
it states it:

- camera: 640 x 480 (Table 20, line ~4905), principal point (324, 241) ("the actual center is
  about 324, 241", line ~4555), focal 265 px (DSC's 264.99, Table 17), parabolic mirror
  ``xi = 1`` (line ~2460: xi "converged towards 1.0"); no distortion (the thesis gives none);
- board: "five rows of seven squares or a total of 48 corner points" (Table 12, line ~2600),
  i.e. the 6 x 8 grid of all square corners, border included (:data:`THESIS_BOARD_SIZE`); the
  square size is not given, 0.1 m is kept;
- partly obscured boards per set, Table 16 (line ~4250): sparse 4 of 10, moderate 5 of 25, dense
  14 of 47 boards cut by the support bars, every other board clear of them
  (:data:`THESIS_OBSCURED`); the text beside the table says instead that the moderate set had no
  obscured board and the dense set ten: the table's counts are used. Table 16's "clarity"
  (4 of 10, 16 of 25, 28 of 47 clear) is modelled as ``unclear_blur_px`` of blur on the other
  boards.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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
#: The dissertation's camera (``thesis`` preset, see the module docstring).
THESIS_IR_CAMERA = MeiCamera(
    K=np.array([[265.0, 0.0, 324.0], [0.0, 265.0, 241.0], [0.0, 0.0, 1.0]]), xi=1.0
)
THESIS_IMAGE_SIZE = (640, 480)
#: (cols, rows) of the thesis's board points: 7 x 5 squares, all 8 x 6 = 48 corners.
THESIS_BOARD_SIZE = (8, 6)
#: Boards partly obscured by the support bars in each set (Table 16).
THESIS_OBSCURED = {"sparse": 4, "moderate": 5, "dense": 14}
#: Boards of each set judged clear (Table 16); the others are blurred in the ``thesis`` preset.
THESIS_CLEAR = {"sparse": 4, "moderate": 16, "dense": 28}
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
    obscured_boards: int | None = None,
    unclear_boards: int = 0,
    unclear_blur_px: float = 0.0,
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
    obscured_boards : None (any board may be cut by the bars), or exactly this many boards (the
        first ones) partly hidden by the bars and all others clear of them (Table 16)
    unclear_boards, unclear_blur_px : the last ``unclear_boards`` boards get ``unclear_blur_px``
        of blur instead of ``blur_px`` (Table 16's clarity)

    Returns
    -------
    Simulation

    Raises
    ------
    ValueError
        ``n_boards`` < 1, or ``obscured_boards`` / ``unclear_boards`` outside 0..n_boards.
    RuntimeError
        No placement satisfies the ranges within 100 tries per board.
    """
    if n_boards < 1:
        raise ValueError(f"n_boards must be at least 1, got {n_boards}")
    for name, count in (("obscured_boards", obscured_boards), ("unclear_boards", unclear_boards)):
        if count is not None and not 0 <= count <= n_boards:
            raise ValueError(f"{name} must lie in 0..n_boards ({n_boards}), got {count}")
    if obscured_boards is not None and obscured_boards and not support_bars:
        raise ValueError("obscured_boards > 0 needs support_bars to obscure the boards with")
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
        if obscured_boards is not None and (len(img) < obscured_boards) != bool(hidden.any()):
            continue
        if len(img) >= n_boards - unclear_boards:
            noisy = proj + rng.normal(
                scale=float(np.hypot(noise_px, BLUR_TO_NOISE * unclear_blur_px)), size=proj.shape
            )
        else:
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


@dataclass(frozen=True)
class SimulatorPreset:
    """A simulated rig: camera, image, board and per-set obscuration (see the module docstring).

    Attributes
    ----------
    camera : the true intrinsics
    image_size : (width, height), pixels
    board_size : (cols, rows) board points; square : their spacing, metres
    polar_range_deg, distance_range : where the board centres are drawn (degrees, metres)
    obscured : board set -> boards partly hidden by the bars (None: left to chance)
    clear : board set -> boards not blurred (None: all clear)
    unclear_blur_px : blur of the boards that are not clear, pixels
    """

    camera: MeiCamera
    image_size: tuple[int, int]
    board_size: tuple[int, int]
    square: float
    polar_range_deg: tuple[float, float]
    distance_range: tuple[float, float]
    obscured: dict[str, int] | None = None
    clear: dict[str, int] | None = None
    unclear_blur_px: float = 0.0


PRESETS = {
    "default": SimulatorPreset(IR_CAMERA, IR_IMAGE_SIZE, (6, 9), 0.1, (40.0, 85.0), (0.8, 1.5)),
    "thesis": SimulatorPreset(
        THESIS_IR_CAMERA,
        THESIS_IMAGE_SIZE,
        THESIS_BOARD_SIZE,
        0.1,
        (35.0, 75.0),
        (0.8, 1.5),
        obscured=THESIS_OBSCURED,
        clear=THESIS_CLEAR,
        unclear_blur_px=1.5,
    ),
}


def simulate_preset(
    preset: str, board_set: str, *, noise_px: float = 0.2, seed: int = 0
) -> Simulation:
    """One of the thesis's board sets (:data:`THESIS_SETS`) seen through a preset rig.

    Parameters
    ----------
    preset : a key of :data:`PRESETS`
    board_set : ``sparse``, ``moderate`` or ``dense``
    noise_px : corner noise, pixels per axis
    seed : random placement and noise

    Returns
    -------
    Simulation

    Raises
    ------
    ValueError
        Unknown preset or board set.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    if board_set not in THESIS_SETS:
        raise ValueError(
            f"unknown board set {board_set!r}; expected one of {', '.join(THESIS_SETS)}"
        )
    rig = PRESETS[preset]
    n = THESIS_SETS[board_set]
    return simulate_views(
        n,
        camera=rig.camera,
        image_size=rig.image_size,
        board_size=rig.board_size,
        square=rig.square,
        noise_px=noise_px,
        polar_range_deg=rig.polar_range_deg,
        distance_range=rig.distance_range,
        obscured_boards=None if rig.obscured is None else rig.obscured[board_set],
        unclear_boards=0 if rig.clear is None else n - rig.clear[board_set],
        unclear_blur_px=rig.unclear_blur_px,
        seed=seed,
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m calibration.simulator --preset thesis --set sparse --out corners.json``."""
    import argparse

    from calibration.corners_io import write_corners_json

    parser = argparse.ArgumentParser(
        prog="python -m calibration.simulator",
        description="Write the corners of a simulated board set (a corner file for "
        "python -m calibration --corners) and print the true camera.",
    )
    parser.add_argument("--preset", choices=sorted(PRESETS), default="default")
    parser.add_argument("--set", dest="board_set", choices=sorted(THESIS_SETS), default="sparse")
    parser.add_argument("--noise-px", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="corner file (.json) to write")
    args = parser.parse_args(argv)
    sim = simulate_preset(args.preset, args.board_set, noise_px=args.noise_px, seed=args.seed)
    write_corners_json(sim.corners, args.out)
    K = sim.camera.K
    print(
        f"{args.preset} / {args.board_set}: {sim.corners.n_views} boards, "
        f"{int(np.sum(sim.n_occluded > 0))} partly obscured; true fx {K[0, 0]:g} fy {K[1, 1]:g} "
        f"cx {K[0, 2]:g} cy {K[1, 2]:g} xi {sim.camera.xi:g}; wrote {args.out}"
    )
    return 0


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


if __name__ == "__main__":
    import sys

    sys.exit(main())
