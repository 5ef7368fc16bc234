"""Chessboard detection and four-corner clicks: synthetic boards whose corners are known
exactly, clear errors, and the real catadioptric images of ../shared."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from calibration.corner_set import CornerSet
from calibration.corners_io import read_corners
from calibration.detection import (
    DetectedCorners,
    detect_chessboards,
    load_clicks,
    outer_corner_indices,
    refine_clicks,
)

BOARD = (5, 4)  # inner corners (cols, rows)
SQUARE_PX = 12.0  # board frame, before the homography
SIZE = (240, 200)


def _homographies() -> list[np.ndarray]:
    """Board frame (square = SQUARE_PX) to image, three different oblique views."""
    out = []
    for angle, tilt, shift in [
        (0.1, 0.0008, (40, 30)),
        (-0.2, -0.0006, (55, 45)),
        (0.3, 0.0, (70, 25)),
    ]:
        c, s = np.cos(angle), np.sin(angle)
        out.append(
            np.array(
                [[1.6 * c, -1.6 * s, shift[0]], [1.6 * s, 1.6 * c, shift[1]], [tilt, 0.0, 1.0]]
            )
        )
    return out


def _render(homography: np.ndarray, supersample: int = 4) -> np.ndarray:
    """(H, W) uint8 chessboard seen through ``homography``, each pixel the mean of
    supersample^2 samples (pixel centres at integer coordinates), white paper around it."""
    width, height = SIZE
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    xs = (np.arange(width)[:, None] + offsets[None, :]).ravel()
    ys = (np.arange(height)[:, None] + offsets[None, :]).ravel()
    grid_x, grid_y = np.meshgrid(xs, ys)
    points = np.stack([grid_x, grid_y, np.ones_like(grid_x)], axis=-1) @ np.linalg.inv(homography).T
    bx, by = points[..., 0] / points[..., 2], points[..., 1] / points[..., 2]
    cols, rows = BOARD
    inside = (bx >= 0) & (bx < (cols + 1) * SQUARE_PX) & (by >= 0) & (by < (rows + 1) * SQUARE_PX)
    black = ((np.floor(bx / SQUARE_PX) + np.floor(by / SQUARE_PX)) % 2 == 0) & inside
    value = np.where(black, 20.0, 235.0)
    value = value.reshape(height, supersample, width, supersample).mean(axis=(1, 3))
    return np.clip(np.rint(value), 0, 255).astype(np.uint8)


def _true_corners(homography: np.ndarray) -> np.ndarray:
    cols, rows = BOARD
    gx, gy = np.meshgrid(np.arange(1, cols + 1) * SQUARE_PX, np.arange(1, rows + 1) * SQUARE_PX)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.ones(cols * rows)]) @ homography.T
    return pts[:, :2] / pts[:, 2:]


def _match_order(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-corner error for the better of the two orders a non-square board is found in."""
    straight = np.linalg.norm(found - truth, axis=1)
    turned = np.linalg.norm(found[::-1] - truth, axis=1)
    return straight if straight.mean() < turned.mean() else turned


@pytest.fixture(scope="module")
def board_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("boards")
    truths = {}
    for i, homography in enumerate(_homographies()):
        name = f"view{i + 1}.png"
        cv2.imwrite(str(folder / name), _render(homography))
        truths[name] = _true_corners(homography)
    cv2.imwrite(str(folder / "view10_blank.png"), np.full(SIZE[::-1], 128, np.uint8))
    (folder / "notes.txt").write_text("not an image")
    return folder, truths


def test_detects_synthetic_boards_to_subpixel_accuracy(board_folder):
    folder, truths = board_folder
    corners = detect_chessboards(folder, BOARD, square_size=0.05)
    assert isinstance(corners, DetectedCorners) and isinstance(corners, CornerSet)
    assert corners.names == ["view1.png", "view2.png", "view3.png"]  # natural order, txt ignored
    assert corners.failed == ["view10_blank.png"]
    assert corners.image_size == SIZE and corners.board_size == BOARD
    for name, found in zip(corners.names, corners.image_points, strict=True):
        assert found.shape == (20, 2)
        assert _match_order(found, truths[name]).max() < 0.15  # px
    np.testing.assert_allclose(
        corners.object_points[0][:6, :2],
        [[0, 0], [0.05, 0], [0.1, 0], [0.15, 0], [0.2, 0], [0, 0.05]],
    )


def test_names_select_images(board_folder):
    folder, _ = board_folder
    corners = detect_chessboards(folder, BOARD, names=["view3.png", "view1.png", "view2.png"])
    assert corners.names == ["view3.png", "view1.png", "view2.png"] and corners.failed == []


def test_detection_errors_name_the_folder(board_folder, tmp_path):
    folder, _ = board_folder
    with pytest.raises(ValueError, match=rf"{folder}.*found in 2 image\(s\).*view10_blank.png"):
        detect_chessboards(folder, BOARD, names=["view1.png", "view2.png", "view10_blank.png"])
    with pytest.raises(ValueError, match="is not a folder"):
        detect_chessboards(folder / "view1.png", BOARD)
    with pytest.raises(ValueError, match="holds no image files"):
        detect_chessboards(tmp_path, BOARD)
    with pytest.raises(ValueError, match="do not exist"):
        detect_chessboards(folder, BOARD, names=["missing.png"])
    with pytest.raises(ValueError, match="two integers >= 2"):
        detect_chessboards(folder, (1, 4))
    with pytest.raises(ValueError, match="square_size"):
        detect_chessboards(folder, BOARD, square_size=-1)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    cv2.imwrite(str(mixed / "a.png"), np.zeros((10, 10), np.uint8))
    cv2.imwrite(str(mixed / "b.png"), np.zeros((12, 10), np.uint8))
    with pytest.raises(ValueError, match="b.png is 10x12 but the other images are 10x10"):
        detect_chessboards(mixed, BOARD)


def _write_clicks(path, views, **extra):
    path.write_text(json.dumps({"views": views, **extra}))
    return path


def _click_views(truths, offset_px: float):
    rng = np.random.default_rng(0)
    views = []
    for name in sorted(truths):
        outer = truths[name][outer_corner_indices(BOARD)]
        offsets = rng.normal(size=(4, 2))
        offsets *= offset_px / np.linalg.norm(offsets, axis=1, keepdims=True)
        views.append({"image": name, "corners": (outer + offsets).tolist()})
    return views


def test_corner_assist_pulls_clicks_onto_the_corners(board_folder, tmp_path):
    folder, truths = board_folder
    views = _click_views(truths, offset_px=3.0)
    clicks = _write_clicks(
        tmp_path / "clicks.json", views, board_size=list(BOARD), square_size=0.05
    )
    corners = load_clicks(clicks, images_folder=folder)
    assert corners.names == sorted(truths) and corners.image_size == SIZE
    for name, found, shifts in zip(
        corners.names, corners.image_points, corners.click_shifts, strict=True
    ):
        np.testing.assert_allclose(found, truths[name][outer_corner_indices(BOARD)], atol=0.15)
        np.testing.assert_allclose(shifts, 3.0, atol=0.2)
    width, height = 4 * 0.05, 3 * 0.05
    np.testing.assert_allclose(
        corners.object_points[0], [[0, 0, 0], [width, 0, 0], [width, height, 0], [0, height, 0]]
    )


def test_clicks_without_images_are_kept_as_given(board_folder, tmp_path):
    _, truths = board_folder
    views = _click_views(truths, offset_px=2.0)
    clicks = _write_clicks(tmp_path / "c.json", views, extent=[1.0, 0.6], image_size=list(SIZE))
    corners = load_clicks(clicks)
    np.testing.assert_allclose(corners.image_points[0], views[0]["corners"])
    np.testing.assert_allclose(corners.click_shifts[0], 0.0)
    assert corners.board_size is None
    np.testing.assert_allclose(corners.object_points[1][2], [1.0, 0.6, 0.0])


def test_refine_clicks_keeps_a_click_without_a_corner_nearby():
    flat = np.full((60, 60), 100, np.uint8)
    refined, shifts = refine_clicks(flat, np.array([[30.0, 30.0]]), assist_radius=6)
    assert shifts[0] <= 6.0 and np.linalg.norm(refined[0] - [30.0, 30.0]) <= 6.0
    with pytest.raises(ValueError, match="assist_radius"):
        refine_clicks(flat, np.array([[30.0, 30.0]]), assist_radius=1)


def test_click_file_errors_name_the_file_and_view(board_folder, tmp_path):
    folder, truths = board_folder
    views = _click_views(truths, offset_px=0.0)
    size = {"image_size": list(SIZE)}
    physical = {"board_size": list(BOARD), "square_size": 0.05}
    crossed = [dict(v) for v in views]
    c = crossed[1]["corners"]
    crossed[1]["corners"] = [c[0], c[2], c[1], c[3]]
    three = [dict(v) for v in views]
    three[0]["corners"] = three[0]["corners"][:3]
    outside = [dict(v) for v in views]
    outside[2]["corners"] = [[-5.0, 1.0]] + outside[2]["corners"][1:]
    cases = [
        (_write_clicks(tmp_path / "a.json", views, **size), "physical size is unknown"),
        (
            _write_clicks(tmp_path / "b.json", crossed, **size, **physical),
            "view 'view2.png'.*self-crossing",
        ),
        (
            _write_clicks(tmp_path / "c.json", three, **size, **physical),
            "view 'view1.png'.*4 \\[u, v\\]",
        ),
        (
            _write_clicks(tmp_path / "d.json", outside, **size, **physical),
            "corners \\[0\\] lie outside",
        ),
        (_write_clicks(tmp_path / "e.json", views[:2], **size, **physical), "at least 3"),
        (_write_clicks(tmp_path / "f.json", views, **physical), "no 'image_size'"),
        (
            _write_clicks(tmp_path / "h.json", views, image_size=["wide", 960], **physical),
            "h.json: image size must be \\[width, height\\]",
        ),
    ]
    for path, match in cases:
        with pytest.raises(ValueError, match=match):
            load_clicks(path)
    with pytest.raises(ValueError, match="disagrees with the argument"):
        load_clicks(tmp_path / "b.json", board_size=(6, 9))
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ValueError, match="broken.json is not valid JSON"):
        load_clicks(tmp_path / "broken.json")
    with pytest.raises(ValueError, match="does not exist"):
        load_clicks(tmp_path / "nothing.json")
    missing_image = _write_clicks(
        tmp_path / "g.json", [dict(v, image="gone.png") for v in views], **physical
    )
    with pytest.raises(ValueError, match="gone.png does not exist"):
        load_clicks(missing_image, images_folder=folder)


# ------------------------------------------------------------------------------ real images


@pytest.fixture(scope="module")
def real_detection(shared):
    return detect_chessboards(shared / "data" / "omnicalib" / "catadioptric_images", (6, 9), 0.2)


def _xml_image_points(shared) -> list[np.ndarray]:
    return read_corners(shared / "data" / "omnicalib" / "omni_calib_data.xml").image_points


@pytest.mark.shared
@pytest.mark.slow
def test_real_catadioptric_images_are_detected(real_detection, shared):
    # Measured: all 18 images give a board (9.jpg only after the kit's grey conversion).
    assert real_detection.n_views >= 15, real_detection.failed
    assert real_detection.image_size == (1280, 960)
    # Each of the 15 views of omni_calib_data.xml matches one detected image within ~1 px
    # (measured mean distances 0.3-0.9 px; the file's corners come from another refinement).
    detected = real_detection.image_points
    for reference in _xml_image_points(shared):
        distances = [_match_order(found, reference).mean() for found in detected]
        assert min(distances) < 1.2


@pytest.mark.shared
@pytest.mark.slow
def test_real_clicks_are_refined_onto_the_detected_corners(real_detection, shared, tmp_path):
    folder = shared / "data" / "omnicalib" / "catadioptric_images"
    chosen = ["1.jpg", "6.jpg", "12.jpg"]
    rng = np.random.default_rng(5)
    views, truth = [], []
    for name in chosen:
        outer = real_detection.image_points[real_detection.names.index(name)][
            outer_corner_indices((6, 9))
        ]
        offsets = rng.normal(size=(4, 2))
        offsets *= 3.0 / np.linalg.norm(offsets, axis=1, keepdims=True)
        views.append({"image": name, "corners": (outer + offsets).tolist()})
        truth.append(outer)
    clicks = _write_clicks(tmp_path / "real.json", views, board_size=[6, 9], square_size=0.2)
    corners = load_clicks(clicks, images_folder=folder)
    errors = np.concatenate(
        [np.linalg.norm(a - b, axis=1) for a, b in zip(corners.image_points, truth, strict=True)]
    )
    assert np.median(errors) < 0.3 and errors.max() < 1.0, errors
