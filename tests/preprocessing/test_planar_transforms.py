"""Fitting, projecting and comparing the registration models; the polarity-free edge maps."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing.edge_maps import gradient_magnitude, orientation_edges
from preprocessing.planar_transforms import (
    MODELS,
    apply_matrix,
    fit_model,
    frame_corners,
    mean_corner_error,
    nearest_model,
    pixel_scaling,
)

EXAMPLES = {
    "translation": np.array([[1.0, 0, 4], [0, 1, -3], [0, 0, 1]]),
    "similarity": np.array([[0.98, -0.17, 5], [0.17, 0.98, -2], [0, 0, 1]]),
    "affine": np.array([[1.1, 0.1, 5], [-0.05, 0.9, -2], [0, 0, 1]]),
    "homography": np.array([[1.1, 0.1, 5], [-0.05, 0.9, -2], [1e-3, -2e-3, 1]]),
}


@pytest.mark.parametrize("model", MODELS)
def test_fit_model_recovers_its_own_model(model):
    points = np.array([[0, 0], [63, 0], [63, 47], [0, 47], [30, 20]], float)
    fitted = fit_model(points, apply_matrix(EXAMPLES[model], points), model)
    assert mean_corner_error(fitted, EXAMPLES[model], (48, 64)) < 1e-4


def test_nearest_similarity_of_an_affine_drops_the_shear():
    projected = nearest_model(EXAMPLES["affine"], "similarity", (48, 64))
    assert projected[0, 0] == pytest.approx(projected[1, 1])
    assert projected[0, 1] == pytest.approx(-projected[1, 0])
    assert mean_corner_error(nearest_model(EXAMPLES["similarity"], "similarity", (48, 64)),
                             EXAMPLES["similarity"], (48, 64)) < 1e-9  # fmt: skip


def test_pixel_scaling_follows_cv2_resize_pixel_centres():
    corners = apply_matrix(pixel_scaling((10, 20), (20, 40)), frame_corners((10, 20)))
    assert corners.tolist() == [[0.5, 0.5], [38.5, 0.5], [38.5, 18.5], [0.5, 18.5]]


@pytest.mark.parametrize("edges", [gradient_magnitude, orientation_edges])
def test_edge_maps_do_not_see_polarity(edges):
    rng = np.random.default_rng(0)
    frame = rng.uniform(0, 255, (40, 48)).astype(np.float32)
    np.testing.assert_allclose(edges(frame), edges(255 - frame), atol=1e-4)
    assert not np.allclose(edges(frame), edges(frame[::-1].copy()), atol=1e-2)  # not blind
    assert not np.any(edges(np.full((20, 20), 7, np.float32)))  # flat: all zeros
