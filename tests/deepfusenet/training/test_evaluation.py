"""Metrics of a hand-made confusion matrix whose answers are worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from deepfusenet.training.evaluation import (
    confusion_matrix,
    evaluate_probabilities,
    metrics_from_confusion,
)

CLASSES = ["grass", "non_vegetation", "trees"]
# rows = truth, columns = predicted
CONFUSION = np.array([[8, 1, 1], [2, 6, 0], [0, 3, 9]])


def test_metrics_of_hand_made_confusion():
    metrics = metrics_from_confusion(CONFUSION, CLASSES, ["grass", "trees"])
    assert metrics["accuracy"] == pytest.approx(23 / 30)
    grass = metrics["per_class"]["grass"]
    assert grass["precision"] == pytest.approx(8 / 10)
    assert grass["recall"] == pytest.approx(8 / 10)
    assert grass["f1"] == pytest.approx(0.8)
    non = metrics["per_class"]["non_vegetation"]
    assert (non["precision"], non["recall"]) == (pytest.approx(6 / 10), pytest.approx(6 / 8))
    assert non["f1"] == pytest.approx(2 * 0.6 * 0.75 / 1.35)
    # vegetation = grass + trees: 22 images, 4 predicted non_vegetation -> TPR 18/22
    assert metrics["vegetation_tpr"] == pytest.approx(18 / 22)
    # non_vegetation: 8 images, 2 predicted grass -> FPR 2/8
    assert metrics["vegetation_fpr"] == pytest.approx(2 / 8)
    assert metrics["confusion_matrix_order"] == CLASSES
    assert metrics["confusion_matrix"] == CONFUSION.tolist()


def test_empty_ratios_are_nan_not_zero():
    confusion = np.array([[3, 0], [0, 0]])
    metrics = metrics_from_confusion(confusion, ["grass", "non_vegetation"], ["grass"])
    assert math.isnan(metrics["vegetation_fpr"])
    assert math.isnan(metrics["per_class"]["non_vegetation"]["recall"])


def test_from_probabilities():
    probabilities = np.array([[0.9, 0.1, 0.0], [0.2, 0.7, 0.1], [0.1, 0.1, 0.8], [0.6, 0.3, 0.1]])
    labels = np.array([0, 1, 2, 2])
    metrics = evaluate_probabilities(probabilities, labels, CLASSES, ["grass", "trees"])
    assert metrics["confusion_matrix"] == [[1, 0, 0], [0, 1, 0], [1, 0, 1]]
    assert metrics["accuracy"] == pytest.approx(0.75)


def test_refusals():
    with pytest.raises(ValueError, match="not among the classes"):
        metrics_from_confusion(CONFUSION, CLASSES, ["shrubs"])
    with pytest.raises(ValueError, match="outside 0..2"):
        confusion_matrix([0, 3], [0, 1], 3)
