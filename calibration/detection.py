"""Board corners from images: automatic chessboard detection, and four clicked corners with
corner-assist refinement for boards that detection cannot find (blurry, low-resolution IR).

Both readers return a ``DetectedCorners``: a ``CornerSet`` with two extra fields, ``failed``
(images where no board was found) and ``click_shifts`` (how far corner-assist moved each click).

Corner order and board frame (both readers)
-------------------------------------------
``board_size = (cols, rows)`` counts INNER corners (OpenCV's ``patternSize``). Detected corners
are in OpenCV's order, row by row with ``cols`` corners per row; the object point of corner
``(i, j)`` (column ``i``, row ``j``) is ``(i * square_size, j * square_size, 0)``. A
non-square pattern (cols != rows) is found in one of two orders 180 degrees apart; both are
valid correspondences (the pose absorbs the turn). A square pattern is ambiguous by 90 degrees:
prefer cols != rows.

Four-corner click file (``load_clicks``), JSON::

    {
      "board_size": [6, 9],          # inner corners (cols, rows); or give "extent" instead
      "square_size": 0.2,            # board units per square (with board_size)
      "extent": [1.0, 1.6],          # optional: (W, H) between the clicked corners, board units
      "image_size": [1280, 960],     # (width, height); optional when images are available
      "views": [
        {"image": "1.jpg", "corners": [[u0, v0], [u1, v1], [u2, v2], [u3, v3]]},
        ...
      ]
    }

The four clicks of a view are the OUTERMOST INNER corners (the X-junctions a detector would
return at the grid's ends, which corner-assist can lock on), in this order, going round the
board: ``(0, 0)``, ``(W, 0)``, ``(W, H)``, ``(0, H)`` in the board frame, with
``W = (cols - 1) * square_size`` and ``H = (rows - 1) * square_size`` (or ``extent``). In
detection order that is corner 0, corner ``cols - 1``, the last corner, and corner
``(rows - 1) * cols``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.corner_set import CornerSet
from calibration.corners_io import check_image_size
from preprocessing.image_io import IMAGE_SUFFIXES, read_thermal, read_visual

__all__ = [
    "DetectedCorners",
    "detect_chessboards",
    "detect_chessboard",
    "load_clicks",
    "refine_clicks",
    "outer_corner_indices",
    "board_points",
]

_MIN_BOARDS = 3
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)


@dataclass
class DetectedCorners(CornerSet):
    """A CornerSet read from images.

    Attributes
    ----------
    failed : names of the images where no board was found (``detect_chessboards``)
    click_shifts : per view, (4,) float64 ndarray, pixels that corner-assist moved each click
        (``load_clicks`` with images; zeros without images); empty for detection
    """

    failed: list[str] = field(default_factory=list)
    click_shifts: list[np.ndarray] = field(default_factory=list)


def outer_corner_indices(board_size: tuple[int, int]) -> np.ndarray:
    """Indices, in detection order, of the four outer inner corners in click order:
    ``(0, 0)``, ``(W, 0)``, ``(W, H)``, ``(0, H)``.

    >>> outer_corner_indices((6, 9)).tolist()
    [0, 5, 53, 48]
    """
    cols, rows = _check_board_size(board_size, "board_size")
    return np.array([0, cols - 1, cols * rows - 1, (rows - 1) * cols])


def _check_board_size(board_size, source: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in board_size)
        valid = all(float(v) == int(v) for v in board_size)
    except (TypeError, ValueError):
        raise ValueError(
            f"{source} must be (cols, rows) inner corners, got {board_size!r}"
        ) from None
    if not valid or cols < 2 or rows < 2:
        raise ValueError(f"{source} must be two integers >= 2 (inner corners), got {board_size!r}")
    return cols, rows


def _check_square_size(square_size, source: str) -> float:
    try:
        value = float(square_size)
    except (TypeError, ValueError):
        raise ValueError(f"{source} must be a positive number, got {square_size!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{source} must be a positive number, got {square_size!r}")
    return value


def _natural_key(name: str) -> list:
    """Sort key putting "2.jpg" before "10.jpg"."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def read_grey(path: str | Path) -> np.ndarray:
    """An image as (H, W) uint8 grey for corner detection.

    Grey, RGB-encoded grey and 16-bit thermal frames go through the kit's thermal normalisation
    (``preprocessing.image_io.read_thermal``: 16-bit frames are percentile-stretched); colour
    frames are converted with ``cv2.COLOR_RGB2GRAY``.

    Raises
    ------
    ValueError
        The file is missing or cannot be decoded (message from ``image_io``).
    """
    try:
        grey = read_thermal(path)
    except ValueError as error:
        if "3 different channels" not in str(error):
            raise
        return cv2.cvtColor(read_visual(path), cv2.COLOR_RGB2GRAY)
    return np.clip(np.rint(grey), 0, 255).astype(np.uint8)


def _read_sized(
    path: Path, image_size: tuple[int, int] | None
) -> tuple[np.ndarray, tuple[int, int]]:
    """``read_grey(path)`` and its (width, height), which must equal ``image_size`` when given."""
    grey = read_grey(path)
    size = (grey.shape[1], grey.shape[0])
    if image_size is not None and size != tuple(image_size):
        raise ValueError(
            f"{path} is {size[0]}x{size[1]} but the other images are "
            f"{image_size[0]}x{image_size[1]}; calibrate one camera (one image size) at a time"
        )
    return grey, size


def _subpix_half_window(corners: np.ndarray, cols: int, rows: int) -> int:
    """Half window for cornerSubPix: 40 % of the smallest spacing of neighbouring corners
    (so the window never reaches a neighbour), between 2 and 11 px."""
    grid = corners.reshape(rows, cols, 2)
    spacing = min(
        float(np.linalg.norm(np.diff(grid, axis=1), axis=2).min()),
        float(np.linalg.norm(np.diff(grid, axis=0), axis=2).min()),
    )
    return int(np.clip(np.floor(0.4 * spacing), 2, 11))


def detect_chessboard(grey: np.ndarray, board_size: tuple[int, int]) -> np.ndarray | None:
    """Inner corners of one chessboard in a grey image, or None when none is found.

    ``cv2.findChessboardCorners`` (adaptive threshold, normalised image) first, then
    ``cv2.findChessboardCornersSB`` (exhaustive, accuracy) when it fails; the classic
    detector's corners are refined by ``cv2.cornerSubPix`` with a window that adapts to the
    board's smallest square (see ``_subpix_half_window``).

    Parameters
    ----------
    grey : (H, W) uint8 ndarray
    board_size : (cols, rows) inner corners

    Returns
    -------
    corners : (cols * rows, 2) float64 ndarray, pixels, detection order; or None (also for
        an image smaller than ``2 * (max(cols, rows) + 1)`` px on a side)
    """
    cols, rows = _check_board_size(board_size, "board_size")
    if min(grey.shape[:2]) < 2 * (max(cols, rows) + 1):
        return None  # too small to hold a board of 2 px squares (and OpenCV asserts on it)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, (cols, rows), flags=flags)
    if found:
        corners = corners.reshape(-1, 2).astype(np.float32)
        half = _subpix_half_window(corners, cols, rows)
        refined = cv2.cornerSubPix(
            grey, corners.reshape(-1, 1, 2), (half, half), (-1, -1), _SUBPIX_CRITERIA
        )
        return refined.reshape(-1, 2).astype(np.float64)
    sb_flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    found, corners = cv2.findChessboardCornersSB(grey, (cols, rows), flags=sb_flags)
    if found:
        return corners.reshape(-1, 2).astype(np.float64)
    return None


def board_points(board_size: tuple[int, int], square: float) -> np.ndarray:
    """(cols * rows, 3) inner-corner coordinates, detection order (row by row), z = 0."""
    cols, rows = board_size
    xs, ys = np.meshgrid(np.arange(cols) * square, np.arange(rows) * square)
    return np.stack([xs.ravel(), ys.ravel(), np.zeros(cols * rows)], axis=1)


def _list_images(folder: Path, names: Sequence[str] | None) -> list[Path]:
    if names is None:
        paths = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
        if not paths:
            raise ValueError(
                f"{folder} holds no image files ({', '.join(sorted(IMAGE_SUFFIXES))}); "
                "point to the folder of calibration images"
            )
        return sorted(paths, key=lambda p: _natural_key(p.name))
    paths = [folder / name for name in names]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise ValueError(f"{folder}: images {missing} named in `names` do not exist")
    return paths


def detect_chessboards(
    folder: str | Path,
    board_size: tuple[int, int] = (6, 9),
    square_size: float = 1.0,
    *,
    names: Sequence[str] | None = None,
) -> DetectedCorners:
    """Detect a chessboard in every image of a folder.

    Parameters
    ----------
    folder : folder of calibration images (PNG, JPEG, BMP, TIFF; 8-bit colour or grey,
        16-bit thermal)
    board_size : (cols, rows) inner corners of the board
    square_size : side of a square, board units (e.g. metres)
    names : image file names inside ``folder`` to use, in this order; default all images,
        natural order ("2.jpg" before "10.jpg")

    Returns
    -------
    DetectedCorners
        One view per image with a board (names = file names), ``board_size`` set,
        ``failed`` = the images without one. See the module docstring for the corner order.

    Raises
    ------
    ValueError
        ``folder`` is not a folder or has no images, a named image is missing, images differ
        in size, the board size or square size is invalid, or fewer than 3 boards are found
        (the message names the folder and the failed images).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder} is not a folder; give the folder of calibration images")
    cols, rows = _check_board_size(board_size, "board_size")
    square = _check_square_size(square_size, "square_size")
    object_points = board_points((cols, rows), square)
    found_obj, found_img, found_names, failed = [], [], [], []
    image_size = None
    for path in _list_images(folder, names):
        grey, image_size = _read_sized(path, image_size)
        try:
            corners = detect_chessboard(grey, (cols, rows))
        except cv2.error as error:
            raise ValueError(
                f"{path}: OpenCV failed while searching it for a board: {error}"
            ) from None
        if corners is None:
            failed.append(path.name)
            continue
        found_obj.append(object_points.copy())
        found_img.append(corners)
        found_names.append(path.name)
    if len(found_img) < _MIN_BOARDS:
        raise ValueError(
            f"{folder}: a {cols}x{rows} chessboard was found in {len(found_img)} image(s), "
            f"fewer than the {_MIN_BOARDS} a calibration needs (not found in: {failed}); check "
            "board_size (inner corners, cols x rows) or click the four outer corners "
            "(calibration.detection.load_clicks)"
        )
    return DetectedCorners(
        object_points=found_obj,
        image_points=found_img,
        image_size=image_size,
        names=found_names,
        board_size=(cols, rows),
        failed=failed,
    )


# --------------------------------------------------------------------------------------------
# Four clicked corners
# --------------------------------------------------------------------------------------------


def _segments_cross(p1, p2, p3, p4) -> bool:
    """Whether segments p1-p2 and p3-p4 cross at an interior point."""

    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    return (
        orient(p1, p2, p3) * orient(p1, p2, p4) < 0 and orient(p3, p4, p1) * orient(p3, p4, p2) < 0
    )


def _check_clicks(corners, source: str, image_size: tuple[int, int] | None) -> np.ndarray:
    arr = np.asarray(corners, dtype=np.float64) if corners is not None else np.empty(0)
    if arr.shape != (4, 2):
        raise ValueError(
            f"{source}: 'corners' must be 4 [u, v] pixel pairs in the order (0,0), (W,0), (W,H), "
            f"(0,H), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{source}: corners contain NaN or infinity")
    if np.unique(arr, axis=0).shape[0] != 4:
        raise ValueError(f"{source}: two clicked corners are identical")
    area = 0.5 * abs(
        np.dot(arr[:, 0], np.roll(arr[:, 1], -1)) - np.dot(arr[:, 1], np.roll(arr[:, 0], -1))
    )
    if area < 1.0:
        raise ValueError(f"{source}: the four corners are collinear (area {area:.3g} px^2)")
    if _segments_cross(arr[0], arr[1], arr[2], arr[3]) or _segments_cross(
        arr[1], arr[2], arr[3], arr[0]
    ):
        raise ValueError(
            f"{source}: the four corners form a self-crossing quadrilateral; click them in "
            "order round the board: (0,0), (W,0), (W,H), (0,H)"
        )
    if image_size is not None:
        width, height = image_size
        outside = (
            (arr[:, 0] < 0) | (arr[:, 0] > width - 1) | (arr[:, 1] < 0) | (arr[:, 1] > height - 1)
        )
        if np.any(outside):
            raise ValueError(
                f"{source}: corners {np.flatnonzero(outside).tolist()} lie outside the "
                f"{width}x{height} image"
            )
    return arr


def refine_clicks(
    grey: np.ndarray, clicks: np.ndarray, *, assist_radius: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Corner-assist: move each click onto the nearest chessboard X-junction.

    Within ``assist_radius`` px of each click, the pixel of strongest Shi-Tomasi corner
    response (``cv2.cornerMinEigenVal``, 5 px block) is taken, then refined to sub-pixel by
    ``cv2.cornerSubPix`` (half window ``max(2, assist_radius // 2)``). A refinement that ends
    farther than ``assist_radius`` from the click (a blurry patch without a corner) is
    discarded and the click is kept as given.

    Parameters
    ----------
    grey : (H, W) uint8 ndarray
    clicks : (K, 2) pixels
    assist_radius : search radius, pixels (>= 2)

    Returns
    -------
    refined : (K, 2) float64 ndarray, pixels
    shifts : (K,) float64 ndarray, pixels between each click and its refined position
        (0 where the click was kept)
    """
    if int(assist_radius) != assist_radius or assist_radius < 2:
        raise ValueError(f"assist_radius must be an integer >= 2 px, got {assist_radius!r}")
    radius = int(assist_radius)
    clicks = np.asarray(clicks, dtype=np.float64).reshape(-1, 2)
    height, width = grey.shape
    starts = clicks.copy()
    margin = radius + 3
    for k, (u, v) in enumerate(clicks):
        x0, x1 = max(int(round(u)) - margin, 0), min(int(round(u)) + margin + 1, width)
        y0, y1 = max(int(round(v)) - margin, 0), min(int(round(v)) + margin + 1, height)
        patch = np.ascontiguousarray(grey[y0:y1, x0:x1])
        if patch.shape[0] < 5 or patch.shape[1] < 5:
            continue
        response = cv2.cornerMinEigenVal(patch, blockSize=5, ksize=3)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        response[(xx - u) ** 2 + (yy - v) ** 2 > radius**2] = -np.inf
        best = np.unravel_index(np.argmax(response), response.shape)
        starts[k] = (xx[best], yy[best])
    half = max(2, radius // 2)
    refined = cv2.cornerSubPix(
        grey, starts.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), _SUBPIX_CRITERIA
    ).reshape(-1, 2)
    refined = refined.astype(np.float64)
    shifts = np.linalg.norm(refined - clicks, axis=1)
    ran_away = ~np.isfinite(shifts) | (shifts > radius)
    refined[ran_away] = clicks[ran_away]
    shifts[ran_away] = 0.0
    return refined, shifts


def load_clicks(
    path: str | Path,
    images_folder: str | Path | None = None,
    board_size: tuple[int, int] | None = None,
    square_size: float | None = None,
    *,
    assist_radius: int = 8,
) -> DetectedCorners:
    """Read a four-corner click file (format in the module docstring).

    Parameters
    ----------
    path : the JSON file
    images_folder : folder of the views' images; when given, each click is refined by
        corner-assist (``refine_clicks``) and the image size is read from the images
    board_size : (cols, rows) inner corners; overrides nothing: it must agree with the file's
        ``board_size`` when both are given
    square_size : board units per square; must agree with the file's when both are given
    assist_radius : corner-assist search radius, pixels

    Returns
    -------
    DetectedCorners
        4 points per view (object points ``(0,0,0), (W,0,0), (W,H,0), (0,H,0)``),
        ``click_shifts`` per view, ``board_size`` when known.

    Raises
    ------
    ValueError
        Unreadable JSON, a missing or contradictory board size / square size / extent, no
        image size, fewer than 3 views, a view without 4 finite distinct corners in order,
        corners outside the image, a missing image, or images of different sizes. Every
        message names the file (and the view).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"click file {path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"click file {path} is not valid JSON: {error}") from None
    if not isinstance(data, dict) or not isinstance(data.get("views"), list):
        raise ValueError(
            f"click file {path} must be a JSON object with a 'views' list (see "
            "calibration.detection's docstring for the format)"
        )
    board = _resolve(data.get("board_size"), board_size, "board_size", path)
    square = _resolve(data.get("square_size"), square_size, "square_size", path)
    cols_rows = _check_board_size(board, f"{path}: board_size") if board is not None else None
    if "extent" in data:
        width_board, height_board = _extent(data["extent"], path)
        if cols_rows is not None and square is not None:
            expected = ((cols_rows[0] - 1) * float(square), (cols_rows[1] - 1) * float(square))
            if not np.allclose(expected, (width_board, height_board)):
                raise ValueError(
                    f"{path}: extent {[width_board, height_board]} disagrees with board_size "
                    f"{list(cols_rows)} and square_size {square} (expected {list(expected)})"
                )
    elif cols_rows is not None and square is not None:
        square = _check_square_size(square, f"{path}: square_size")
        width_board, height_board = (cols_rows[0] - 1) * square, (cols_rows[1] - 1) * square
    else:
        raise ValueError(
            f"{path}: the board's physical size is unknown; give board_size and square_size "
            "(in the file or as arguments) or 'extent': [W, H] in the file"
        )
    views = data["views"]
    if len(views) < _MIN_BOARDS:
        raise ValueError(
            f"{path}: {len(views)} view(s); a calibration needs at least {_MIN_BOARDS}"
        )
    folder = Path(images_folder) if images_folder is not None else None
    if folder is not None and not folder.is_dir():
        raise ValueError(f"images_folder {folder} is not a folder")
    image_size = check_image_size(data["image_size"], path) if "image_size" in data else None
    if folder is None and image_size is None:
        raise ValueError(
            f"{path}: no 'image_size' [width, height] in the file and no images_folder to read "
            "it from"
        )
    object_points = np.array(
        [
            [0.0, 0.0, 0.0],
            [width_board, 0.0, 0.0],
            [width_board, height_board, 0.0],
            [0.0, height_board, 0.0],
        ]
    )
    names, image_points, shifts = [], [], []
    for index, view in enumerate(views):
        if not isinstance(view, dict):
            raise ValueError(f"{path}: views[{index}] must be an object with 'image' and 'corners'")
        name = str(view.get("image", f"view_{index}"))
        source = f"{path}: view {name!r}"
        grey = None
        if folder is not None:
            if "image" not in view:
                raise ValueError(f"{source}: needs an 'image' file name to use images_folder")
            grey, image_size = _read_sized(folder / name, image_size)
        clicks = _check_clicks(view.get("corners"), source, image_size)
        if grey is not None:
            clicks, moved = refine_clicks(grey, clicks, assist_radius=assist_radius)
        else:
            moved = np.zeros(4)
        names.append(name)
        image_points.append(clicks)
        shifts.append(moved)
    return DetectedCorners(
        object_points=[object_points.copy() for _ in image_points],
        image_points=image_points,
        image_size=image_size,
        names=names,
        board_size=cols_rows,
        click_shifts=shifts,
    )


def _resolve(in_file, argument, key: str, path: Path):
    """The file's value or the argument's; ValueError when both are given and differ."""
    if in_file is None:
        return argument
    if argument is None:
        return in_file
    same = np.allclose(np.asarray(in_file, dtype=float), np.asarray(argument, dtype=float))
    if not same:
        raise ValueError(
            f"{path}: {key} {in_file!r} in the file disagrees with the argument {argument!r}"
        )
    return in_file


def _extent(value, path: Path) -> tuple[float, float]:
    try:
        width, height = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: 'extent' must be [W, H] in board units, got {value!r}") from None
    if not (np.isfinite(width) and np.isfinite(height) and width > 0 and height > 0):
        raise ValueError(f"{path}: 'extent' must be two positive numbers, got {value!r}")
    return width, height
