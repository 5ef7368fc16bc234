"""Scaramuzza model and Baseline 1 calibration: round trips, degenerate geometry, known-answer
recovery of a synthetic camera, clear errors, and the real corners of ../shared."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.corner_set import CornerSet
from calibration.corners_io import read_corners
from calibration.scaramuzza import (
    ScaramuzzaParams,
    as_params,
    calibrate_scaramuzza,
    estimate_pose,
    linear_estimate,
    project,
    unproject,
)

IMAGE_SIZE = (640, 480)
# Symmetric affine (e = d): the gauge the refinement uses, so parameters compare one to one.
TRUE = ScaramuzzaParams(
    (322.0, 238.0), (1.001, 0.0005, 0.0005), np.array([150.0, 0.0, -1.5e-3, 1e-7, -1e-9])
)


def _board(cols: int = 6, rows: int = 9, square: float = 0.2) -> np.ndarray:
    gx, gy = np.meshgrid(np.arange(cols) * square, np.arange(rows) * square)
    return np.column_stack([gx.ravel(), gy.ravel(), np.zeros(cols * rows)])


def _views(n_views: int, noise_px: float, seed: int) -> tuple[CornerSet, list[tuple]]:
    """Boards all around a catadioptric camera (polar angle 40-110 deg), all corners inside."""
    rng = np.random.default_rng(seed)
    board = _board()
    objects, images, poses = [], [], []
    while len(objects) < n_views:
        azimuth = rng.uniform(-np.pi, np.pi)
        polar = np.deg2rad(rng.uniform(40, 110))
        direction = np.array(
            [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)]
        )
        z_axis = -direction
        x_axis = np.cross([0.0, 0.0, 1.0], z_axis)
        x_axis /= np.linalg.norm(x_axis)
        rotation = np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])
        tilt, _ = cv2.Rodrigues(rng.normal(0, 0.3, 3))
        rotation = rotation @ tilt
        translation = rng.uniform(1.8, 2.5) * direction - rotation @ np.array([0.5, 0.8, 0.0])
        pixels = project(board @ rotation.T + translation, TRUE)
        inside = np.all(np.isfinite(pixels)) and np.all(
            (pixels >= 0) & (pixels <= np.array(IMAGE_SIZE) - 1)
        )
        if not inside:
            continue
        objects.append(board.copy())
        images.append(pixels + rng.normal(0.0, noise_px, pixels.shape))
        poses.append((rotation, translation))
    return CornerSet(objects, images, IMAGE_SIZE), poses


@pytest.fixture(scope="module")
def exact_views():
    return _views(8, 0.0, seed=0)


@pytest.fixture(scope="module")
def noisy_fit():
    corners, _ = _views(8, 0.3, seed=1)
    return calibrate_scaramuzza(corners, holdout_folds=4)


# ------------------------------------------------------------------------------ the model


@pytest.mark.parametrize("degree", [2, 4, 6])
def test_unproject_then_project_returns_the_pixels(degree):
    poly = np.zeros(degree + 1)
    poly[0], poly[2] = 150.0, -1.5e-3
    params = ScaramuzzaParams((320.0, 240.0), (1.01, 0.002, -0.003), poly)
    rng = np.random.default_rng(degree)
    pixels = rng.uniform([0, 0], IMAGE_SIZE, size=(500, 2))
    rays = unproject(pixels, params)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(project(rays * 3.7, params), pixels, atol=1e-8)


def test_project_then_unproject_returns_the_direction():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(200, 3))
    points[:, 2] = np.abs(points[:, 2])  # the front hemisphere is inside this field of view
    rays = unproject(project(points, TRUE), TRUE)
    np.testing.assert_allclose(
        rays, points / np.linalg.norm(points, axis=1, keepdims=True), atol=1e-10
    )


def test_project_keeps_the_input_shape_and_accepts_the_json_block():
    points = np.ones((2, 3, 3))
    out = project(points, {"scaramuzza": TRUE.to_dict()})
    assert out.shape == (2, 3, 2)
    np.testing.assert_allclose(out, project(points, TRUE))


def test_degenerate_points_are_explicit():
    points = np.array(
        [
            [0.0, 0.0, 2.0],  # on the axis in front: the centre
            [0.0, 0.0, -2.0],  # on the axis behind: no image
            [0.0, 0.0, 0.0],  # the origin: no image
            [np.nan, 0.0, 1.0],  # not finite
        ]
    )
    pixels = project(points, TRUE)
    np.testing.assert_allclose(pixels[0], TRUE.center)
    assert np.all(np.isnan(pixels[1:]))
    # f(rho) = 150 + 1e-3 rho^2 > 0: f(rho) / rho >= 2 sqrt(0.15) ~ 0.77, so a direction with
    # z / sqrt(x^2 + y^2) below that (here 0.5 and -1) is outside the field of view.
    bowl = ScaramuzzaParams((0.0, 0.0), (1.0, 0.0, 0.0), np.array([150.0, 0.0, 1e-3]))
    outside = project(np.array([[2.0, 0.0, 1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 1.0]]), bowl)
    assert np.all(np.isnan(outside[:2])) and np.all(np.isfinite(outside[2]))
    assert np.all(np.isnan(unproject(np.array([[np.nan, 1.0]]), TRUE)))


def test_a_point_at_x_positive_lands_right_of_the_centre():
    """Frame convention shared with the Mei model: a0 > 0, +z at the image centre."""
    u, v = project(np.array([1.0, 0.0, 1.0]), TRUE)
    assert u > TRUE.center[0] + 10 and abs(v - TRUE.center[1]) < 1.0


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"center": [0, 0], "affine": [1, 0, 0]}, "lack"),
        ({"center": [0, 0], "affine": [1, 0, 0], "poly": [-150.0, 0, 1e-3]}, "a0"),
        ({"center": [0, 0], "affine": [1, 2, 0.5], "poly": [150.0, 0, 1e-3]}, "singular"),
        ({"center": [0, np.nan], "affine": [1, 0, 0], "poly": [150.0, 0]}, "NaN"),
        ({"center": [0], "affine": [1, 0, 0], "poly": [150.0, 0]}, "center of 2"),
    ],
)
def test_bad_parameters_are_refused(params, match):
    with pytest.raises(ValueError, match=match):
        as_params(params)


def test_params_of_a_wrong_type_are_refused():
    with pytest.raises(TypeError, match="ScaramuzzaParams or a mapping"):
        project(np.ones(3), [1, 2, 3])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        project(np.ones(2), TRUE)


# ------------------------------------------------------------------------------ calibration


def test_estimate_pose_recovers_a_known_pose(exact_views):
    corners, poses = exact_views
    rvec, tvec, rms = estimate_pose(corners.object_points[2], corners.image_points[2], TRUE)
    rotation, translation = poses[2]
    np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], rotation, atol=1e-8)
    np.testing.assert_allclose(tvec, translation, atol=1e-8)
    assert rms < 1e-8


def test_linear_estimate_alone_gets_close(exact_views):
    corners, _ = exact_views
    linear = linear_estimate(corners)
    params = linear["params"]
    assert linear["rms"] < 0.5  # px; no affine term and a gridded centre
    assert np.hypot(*(np.subtract(params.center, TRUE.center))) < 5.0
    assert params.poly[0] == pytest.approx(TRUE.poly[0], rel=0.01)


def test_refinement_recovers_the_camera_exactly(exact_views):
    corners, _ = exact_views
    result = calibrate_scaramuzza(corners, holdout_folds=0)
    fitted = as_params(result)
    assert result["rms"] < 1e-6
    np.testing.assert_allclose(fitted.center, TRUE.center, atol=1e-4)
    np.testing.assert_allclose(fitted.affine, TRUE.affine, atol=1e-6)
    np.testing.assert_allclose(fitted.poly, TRUE.poly, rtol=1e-5, atol=1e-15)
    assert result["method"] == "scaramuzza" and result["K"] is None and result["xi"] is None
    assert result["views_used"] == 8 and len(result["per_view_rms"]) == 8
    assert result["underdetermined"] is False and result["converged"] is True
    assert result["holdout_rms"] is None and "skipped" in result["holdout_note"]


def test_refinement_reaches_the_noise_level(noisy_fit):
    # 0.3 px per coordinate: the expected RMS of the 2-D error is ~0.3 * sqrt(2) ~ 0.42 px.
    assert 0.33 < noisy_fit["rms"] < 0.45
    assert noisy_fit["linear_rms"] > noisy_fit["rms"]
    assert noisy_fit["rms"] <= noisy_fit["holdout_rms"] < 0.5
    assert all(v is not None for v in noisy_fit["holdout_per_view_rms"])
    center_3sigma = np.asarray(noisy_fit["uncertainties_3sigma"]["center"])
    error = np.abs(np.subtract(noisy_fit["scaramuzza"]["center"], TRUE.center))
    assert np.all(error < center_3sigma), (error, center_3sigma)
    unwrap = noisy_fit["unwrap"]
    assert unwrap["center"] == noisy_fit["scaramuzza"]["center"]
    assert 0 < unwrap["r_inner"] < unwrap["r_outer"]


def test_three_views_cannot_hold_out():
    corners, _ = _views(3, 0.0, seed=4)
    result = calibrate_scaramuzza(corners, holdout_folds=5)
    assert result["holdout_rms"] is None and "fewer than 3 training views" in result["holdout_note"]


def _with(corners: CornerSet, view: int, obj=None, img=None) -> CornerSet:
    objects = [o.copy() for o in corners.object_points]
    images = [i.copy() for i in corners.image_points]
    if obj is not None:
        objects[view] = obj
    if img is not None:
        images[view] = img
    return CornerSet(objects, images, corners.image_size, names=list(corners.names))


def test_bad_corner_sets_are_refused_with_the_view_named(exact_views):
    corners, _ = exact_views
    obj, img = corners.object_points[1], corners.image_points[1]
    nan_img = img.copy()
    nan_img[3, 0] = np.nan
    lifted = obj.copy()
    lifted[0, 2] = 0.5
    line = obj.copy()
    line[:, 1] = 0.0
    line[:, 0] = np.arange(len(line))
    duplicate = img.copy()
    duplicate[1] = duplicate[0]
    cases = [
        (_with(corners, 1, img=nan_img), "view 'view_1': corners contain NaN"),
        (_with(corners, 1, img=img[:-1]), "54 object points but 53 image points"),
        (_with(corners, 1, obj=lifted), "not planar"),
        (_with(corners, 1, obj=line), "collinear"),
        (_with(corners, 1, img=duplicate), "duplicate image points"),
        (_with(corners, 1, obj=obj[:5], img=img[:5]), ">= 6 per view"),
        (CornerSet(corners.object_points[:2], corners.image_points[:2], IMAGE_SIZE), "at least 3"),
    ]
    for bad, match in cases:
        with pytest.raises(ValueError, match=match):
            calibrate_scaramuzza(bad, holdout_folds=0)
    with pytest.raises(TypeError, match="CornerSet"):
        calibrate_scaramuzza({"image_points": []})
    with pytest.raises(ValueError, match="holdout_folds"):
        calibrate_scaramuzza(corners, holdout_folds=1)
    with pytest.raises(ValueError, match="poly_degree"):
        calibrate_scaramuzza(corners, poly_degree=1)


# ------------------------------------------------------------------------------ real data


@pytest.mark.shared
@pytest.mark.slow
def test_real_catadioptric_corners(shared):
    corners = read_corners(shared / "data" / "omnicalib" / "omni_calib_data.xml")
    result = calibrate_scaramuzza(corners, holdout_folds=3)
    # Measured 1.94 px fitted / ~2.2 px held out (the Mei model with tangential terms reaches
    # 0.81 px on the same corners: this polynomial has no decentring term).
    assert result["rms"] < 2.5
    assert result["rms"] < result["holdout_rms"] < 3.0
    assert result["linear_rms"] < 5.0
    assert result["views_used"] == 15
    center = np.asarray(result["scaramuzza"]["center"])
    assert np.all(np.abs(center - np.array([640.0, 480.0])) < 60.0)
