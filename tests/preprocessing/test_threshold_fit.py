"""Index thresholds fitted on training scenes: the grid value of highest pooled IoU."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing import metrics
from preprocessing.scene_io import write_scene
from preprocessing.threshold_fit import DVI_GRID, NDVI_GRID, fit_index_thresholds, fit_threshold


def test_fit_threshold_finds_the_known_best_threshold_across_frames():
    # vegetation: ten at 0.6, two at 0.3; soil: ten at 0.2, three at 0.5, split over two frames
    veg = np.array([0.6] * 10 + [0.3] * 2)
    soil = np.array([0.2] * 10 + [0.5] * 3)
    scores = [veg[None, :6], np.concatenate([veg[6:], soil])[None]]
    truths = [np.ones((1, 6), bool), np.r_[np.ones(6, bool), np.zeros(13, bool)][None]]
    fit = fit_threshold(scores, truths, [0.1, 0.25, 0.4, 0.55])
    # IoU per threshold: 12/25, 12/15, 10/15, 10/12
    np.testing.assert_allclose(fit.ious, [12 / 25, 12 / 15, 10 / 15, 10 / 12])
    assert fit.threshold == 0.55 and fit.iou == pytest.approx(10 / 12)


def test_fit_threshold_matches_pooled_metrics_at_every_grid_value():
    rng = np.random.default_rng(3)
    truths = [rng.random((20, 30)) < 0.3 for _ in range(3)]
    scores = [np.where(t, 0.6, 0.3) + rng.normal(0, 0.2, t.shape) for t in truths]
    grid = np.linspace(-0.5, 1.5, 81)
    fit = fit_threshold(scores, truths, grid)
    expected = [metrics.pooled_metrics([s > t for s in scores], truths)["iou"] for t in grid]
    np.testing.assert_allclose(fit.ious, expected)
    assert fit.threshold == grid[int(np.argmax(expected))]


def test_fit_threshold_refuses_bad_input():
    score, truth = np.zeros((2, 2)), np.zeros((2, 2), bool)
    with pytest.raises(ValueError, match="no vegetation pixel"):
        fit_threshold([score], [truth], [0.5])
    with pytest.raises(ValueError, match="strictly ascending"):
        fit_threshold([score], [~truth], [0.5, 0.1])
    with pytest.raises(ValueError, match="one mask per frame"):
        fit_threshold([score, score], [truth], [0.5])
    with pytest.raises(ValueError, match="shape"):
        fit_threshold([np.zeros((3, 2))], [~truth], [0.5])


def test_fit_index_thresholds_on_a_scene_folder(tmp_path):
    # plants: red 40, IR 120 (NDVI 0.5, DVI 80/255); soil: red 150, IR 160 (NDVI 1/31, DVI 10/255)
    for number in range(2):
        truth = np.zeros((16, 24), bool)
        truth[2 + number : 10, 4:14] = True
        visual = np.where(truth[..., None], [40, 150, 40], [150, 120, 90]).astype(np.uint8)
        ir = np.where(truth, 120, 160).astype(np.uint8)
        write_scene(tmp_path, f"s{number}", visual, ir, np.where(truth, 255, 0).astype(np.uint8))
    fitted = fit_index_thresholds(tmp_path)
    assert fitted["source"] == str(tmp_path.resolve()) and fitted["scenes"] == ["s0", "s1"]
    # every threshold between the two classes is perfect; the lowest such grid value is kept
    assert fitted["indices"]["dvi"] == {"threshold": pytest.approx(10.5 / 255), "iou": 1.0}
    assert fitted["indices"]["ndvi"]["threshold"] == pytest.approx(0.035)
    assert fitted["indices"]["ndvi"]["iou"] == 1.0
    assert NDVI_GRID.size == 401 and DVI_GRID.size == 510
    with pytest.raises(ValueError, match="unknown index"):
        fit_index_thresholds(tmp_path, names=("evi",))
