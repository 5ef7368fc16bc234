"""Reading calibration corners (OpenCV FileStorage XML/YAML or JSON) and validating them.

FileStorage files hold ``objectPoints`` and ``imagePoints`` (sequences of per-view matrices,
as written by OpenCV's calibration samples) and ``imageSize`` ([width, height]); see
``../shared/data/omnicalib/omni_calib_data.xml``. The JSON equivalent is::

    {"image_size": [w, h], "board_size": [cols, rows] (optional),
     "views": [{"name": "1.jpg", "object_points": [[x, y, z], ...],
                "image_points": [[u, v], ...]}, ...]}

(the FileStorage key names ``objectPoints`` / ``imagePoints`` / ``imageSize`` are accepted at the
top level too). :func:`validate_corners` rejects what a calibration cannot use, naming the file
and the view: NaN or infinite coordinates, mismatched point counts, fewer than 4 points,
duplicate corners, collinear corners, and fewer than 3 usable views.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from calibration.corner_set import CornerSet, subset
from preprocessing.atomic_io import write_json_atomic

FILESTORAGE_SUFFIXES = (".xml", ".yml", ".yaml")
MIN_VIEWS = 3
MIN_POINTS_PER_VIEW = 4


class CornersError(ValueError):
    """Corner input that cannot be calibrated; the message lists every problem found."""


def read_corners(path: str | Path, *, drop_invalid_views: bool = False) -> CornerSet:
    """Read and validate a corner file.

    Parameters
    ----------
    path : ``.xml`` / ``.yml`` / ``.yaml`` (OpenCV FileStorage) or ``.json``
    drop_invalid_views : leave out views that fail validation (listed with their problems in
        the returned set's ``dropped``) instead of raising; fewer than 3 remaining views still
        raises

    Returns
    -------
    CornerSet

    Raises
    ------
    CornersError (a ValueError)
        unreadable file, missing keys, or invalid corners (every problem listed).
    """
    path = Path(path)
    if not path.is_file():
        raise CornersError(f"{path}: no such corner file (expected .xml, .yml, .yaml or .json)")
    suffix = path.suffix.lower()
    if suffix in FILESTORAGE_SUFFIXES:
        corners = _read_filestorage(path)
    elif suffix == ".json":
        corners = _read_json(path)
    else:
        raise CornersError(
            f"{path}: unknown corner file type {suffix!r}; expected an OpenCV FileStorage "
            f"({', '.join(FILESTORAGE_SUFFIXES)}) or .json file"
        )
    return validate_corners(corners, source=str(path), drop_invalid_views=drop_invalid_views)


def _read_filestorage(path: Path) -> CornerSet:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as error:  # a truncated file: SystemError from the binding
        raise CornersError(f"{path}: not a readable OpenCV FileStorage file ({error})") from None
    try:
        if not fs.isOpened():
            raise CornersError(f"{path}: OpenCV could not open it as FileStorage")
        missing = [k for k in ("objectPoints", "imagePoints", "imageSize") if fs.getNode(k).empty()]
        if missing:
            raise CornersError(
                f"{path}: missing FileStorage key(s) {missing}; expected objectPoints, "
                "imagePoints (sequences of per-view matrices) and imageSize [width, height]"
            )
        obj = _read_sequence(fs.getNode("objectPoints"), 3, path, "objectPoints")
        img = _read_sequence(fs.getNode("imagePoints"), 2, path, "imagePoints")
        size = _read_size(fs.getNode("imageSize"), path)
    finally:
        fs.release()
    return CornerSet(object_points=obj, image_points=img, image_size=size)


def _read_sequence(node, channels: int, path: Path, key: str) -> list[np.ndarray]:
    if not node.isSeq():
        raise CornersError(f"{path}: {key} must be a sequence of per-view matrices")
    views = []
    for i in range(node.size()):
        mat = node.at(i).mat()
        if mat is None or mat.size % channels:
            raise CornersError(
                f"{path}: {key}[{i}] is not a matrix of {channels}-vectors (got "
                f"{None if mat is None else mat.shape})"
            )
        views.append(np.asarray(mat, dtype=np.float64).reshape(-1, channels))
    return views


def _read_size(node, path: Path) -> tuple[int, int]:
    if node.isSeq() and node.size() == 2:
        w, h = node.at(0).real(), node.at(1).real()
    else:
        mat = node.mat()
        if mat is None or mat.size != 2:
            raise CornersError(f"{path}: imageSize must be [width, height]")
        w, h = np.asarray(mat, dtype=np.float64).ravel()
    return check_image_size((w, h), path)


def check_image_size(size, path) -> tuple[int, int]:
    """``size`` as (width, height) positive integers; CornersError naming ``path`` otherwise."""
    try:
        w, h = (float(v) for v in size)
    except (TypeError, ValueError):
        raise CornersError(f"{path}: image size must be [width, height], got {size!r}") from None
    if not (w >= 1 and h >= 1 and w == int(w) and h == int(h)):
        raise CornersError(f"{path}: image size must be two positive integers, got {size!r}")
    return int(w), int(h)


def _read_json(path: Path) -> CornerSet:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CornersError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise CornersError(f"{path}: expected a JSON object with image_size and views")
    size = data.get("image_size", data.get("imageSize"))
    if size is None:
        raise CornersError(f"{path}: missing 'image_size' [width, height]")
    size = check_image_size(size, path)
    board = data.get("board_size")
    if "views" in data:
        views = data["views"]
        if not isinstance(views, list):
            raise CornersError(f"{path}: 'views' must be a list of objects")
        obj, img, names = [], [], []
        for i, view in enumerate(views):
            if (
                not isinstance(view, dict)
                or "object_points" not in view
                or "image_points" not in view
            ):
                raise CornersError(
                    f"{path}: views[{i}] must be an object with 'object_points' and 'image_points'"
                )
            obj.append(_as_points(view["object_points"], 3, path, f"views[{i}].object_points"))
            img.append(_as_points(view["image_points"], 2, path, f"views[{i}].image_points"))
            names.append(str(view.get("name", f"view_{i}")))
    elif "objectPoints" in data and "imagePoints" in data:
        obj = [
            _as_points(v, 3, path, f"objectPoints[{i}]") for i, v in enumerate(data["objectPoints"])
        ]
        img = [
            _as_points(v, 2, path, f"imagePoints[{i}]") for i, v in enumerate(data["imagePoints"])
        ]
        names = []
    else:
        raise CornersError(f"{path}: missing 'views' (or 'objectPoints' and 'imagePoints')")
    return CornerSet(
        object_points=obj,
        image_points=img,
        image_size=size,
        names=names,
        board_size=None if board is None else (int(board[0]), int(board[1])),
    )


def _as_points(values, channels: int, path: Path, where: str) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise CornersError(f"{path}: {where} must be a list of numbers") from None
    if arr.ndim != 2 or arr.shape[1] != channels:
        raise CornersError(
            f"{path}: {where} must be a list of [{', '.join('xyz'[:channels] if channels == 3 else 'uv')}] "
            f"points, got shape {arr.shape}"
        )
    return arr


def view_problems(object_points: np.ndarray, image_points: np.ndarray) -> list[str]:
    """What makes one view unusable (empty list when it is fine)."""
    obj = np.asarray(object_points, dtype=np.float64)
    img = np.asarray(image_points, dtype=np.float64)
    problems = []
    if len(obj) != len(img):
        problems.append(f"{len(obj)} object points but {len(img)} image points")
        return problems
    if not (np.all(np.isfinite(obj)) and np.all(np.isfinite(img))):
        problems.append("NaN or infinite coordinates")
        return problems
    if len(obj) < MIN_POINTS_PER_VIEW:
        problems.append(f"{len(obj)} points, at least {MIN_POINTS_PER_VIEW} needed")
        return problems
    span_obj = max(float(np.ptp(obj, axis=0).max()), 1e-300)
    span_img = max(float(np.ptp(img, axis=0).max()), 1e-300)
    for label, pts, span in (("object", obj, span_obj), ("image", img, span_img)):
        rounded = np.round(pts / (1e-9 * span)).astype(np.int64)
        n_unique = len(np.unique(rounded, axis=0))
        if n_unique < len(pts):
            problems.append(f"{len(pts) - n_unique} duplicate {label} point(s)")
    for label, pts in (("object", obj), ("image", img)):
        centred = pts - pts.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv[1] <= 1e-9 * sv[0]:
            problems.append(f"{label} points are collinear (a board needs two directions)")
    return problems


def validate_corners(
    corners: CornerSet, *, source: str = "corners", drop_invalid_views: bool = False
) -> CornerSet:
    """Check every view; raise one error listing all problems, or drop the bad views.

    Returns
    -------
    CornerSet (the same object, or a new one without the dropped views, listed in ``dropped``)

    Raises
    ------
    CornersError
        any invalid view (unless ``drop_invalid_views``), or fewer than 3 usable views.
    """
    if len(corners.object_points) != len(corners.image_points):
        raise CornersError(
            f"{source}: {len(corners.object_points)} views of object points but "
            f"{len(corners.image_points)} views of image points; they must pair one to one"
        )
    problems = {}
    for i in range(corners.n_views):
        found = view_problems(corners.object_points[i], corners.image_points[i])
        if found:
            problems[i] = found
    if problems and not drop_invalid_views:
        lines = [f"  view {corners.names[i]!r}: {'; '.join(p)}" for i, p in problems.items()]
        raise CornersError(
            f"{source}: {len(problems)} of {corners.n_views} views are unusable:\n"
            + "\n".join(lines)
            + "\nFix or remove those views (or pass drop_invalid_views / --drop-invalid-views)."
        )
    keep = [i for i in range(corners.n_views) if i not in problems]
    if len(keep) < MIN_VIEWS:
        raise CornersError(
            f"{source}: {len(keep)} usable view(s), at least {MIN_VIEWS} needed for a calibration"
            + (f" ({len(problems)} unusable)" if problems else "")
        )
    if not problems:
        return corners
    kept = subset(corners, keep)
    kept.dropped = [{"name": corners.names[i], "reason": "; ".join(p)} for i, p in problems.items()]
    return kept


def write_corners_json(corners: CornerSet, path: str | Path) -> Path:
    """Write a CornerSet as the JSON format above (atomically)."""
    path = Path(path)
    data = {
        "image_size": [int(corners.image_size[0]), int(corners.image_size[1])],
        "board_size": None if corners.board_size is None else list(corners.board_size),
        "views": [
            {
                "name": name,
                "object_points": np.asarray(o, dtype=float).tolist(),
                "image_points": np.asarray(p, dtype=float).tolist(),
            }
            for name, o, p in zip(
                corners.names, corners.object_points, corners.image_points, strict=True
            )
        ],
    }
    if data["board_size"] is None:
        del data["board_size"]
    return write_json_atomic(path, data)
