"""Known-answer tests of the pixel metrics and the pooled ROC curve."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from preprocessing.metrics import (
    confusion_counts,
    metrics_from_counts,
    per_image_metrics,
    pooled_metrics,
    roc_curve,
    thesis_measures,
)


def test_confusion_counts_known_answer():
    pred = np.array([[1, 1, 0, 0], [1, 0, 0, 0]], bool)
    truth = np.array([[1, 0, 1, 0], [1, 1, 0, 0]], bool)
    assert confusion_counts(pred, truth) == {"tp": 2, "fp": 1, "tn": 3, "fn": 2}


def test_confusion_counts_valid_mask_excludes_pixels():
    pred = np.ones((2, 2), bool)
    truth = np.array([[1, 0], [0, 0]], bool)
    valid = np.array([[1, 1], [0, 0]], bool)
    assert confusion_counts(pred, truth, valid) == {"tp": 1, "fp": 1, "tn": 0, "fn": 0}


def test_metrics_from_counts_definitions():
    m = metrics_from_counts({"tp": 6, "fp": 2, "tn": 10, "fn": 4})
    assert m["tpr"] == pytest.approx(0.6)
    assert m["fpr"] == pytest.approx(2 / 12)
    assert m["precision"] == pytest.approx(0.75)
    assert m["iou"] == pytest.approx(0.5)
    assert m["f1"] == pytest.approx(12 / 18)
    assert m["fp_tp"] == pytest.approx(1 / 3)


def test_metrics_zero_over_zero_is_nan_and_fp_over_zero_tp_is_inf():
    m = metrics_from_counts({"tp": 0, "fp": 3, "tn": 5, "fn": 0})
    assert math.isnan(m["tpr"])
    assert m["fp_tp"] == math.inf
    assert m["iou"] == 0.0


def test_pooled_sums_counts_not_means_of_ratios():
    big_truth = np.zeros((10, 10), bool)
    big_truth[:5] = True
    big_pred = big_truth.copy()  # perfect on 50 vegetation pixels
    small_truth = np.array([[True, False]])
    small_pred = np.array([[False, True]])  # wrong on the tiny image
    pooled = pooled_metrics([big_pred, small_pred], [big_truth, small_truth])
    assert pooled["tp"] == 50 and pooled["fn"] == 1 and pooled["fp"] == 1
    assert pooled["iou"] == pytest.approx(50 / 52)
    per_image = per_image_metrics([big_pred, small_pred], [big_truth, small_truth])
    assert [round(p["iou"], 6) for p in per_image] == [1.0, 0.0]


def test_shape_mismatch_is_rejected():
    with pytest.raises(ValueError, match="same image size"):
        confusion_counts(np.zeros((2, 2), bool), np.zeros((2, 3), bool))
    with pytest.raises(ValueError, match="2 predicted masks but 1"):
        pooled_metrics([np.zeros((2, 2))] * 2, [np.zeros((2, 2))])


def test_roc_curve_matches_direct_thresholding():
    rng = np.random.default_rng(0)
    truths = [rng.random((20, 30)) < 0.4 for _ in range(3)]
    scores = [t * 0.5 + rng.random(t.shape) for t in truths]
    thresholds = np.array([-1.0, 0.2, 0.5, 0.9, 2.0])
    roc = roc_curve(scores, truths, thresholds)
    for j, t in enumerate(thresholds):
        direct = pooled_metrics([s > t for s in scores], truths)
        assert roc["tpr"][j] == pytest.approx(direct["tpr"])
        assert roc["fpr"][j] == pytest.approx(direct["fpr"])
    assert roc["tpr"][0] == 1.0 and roc["fpr"][-1] == 0.0
    assert 0.5 < roc["auc"] <= 1.0
    # The area on the default 256 thresholds against scikit-learn's exact (rank) AUC, and the
    # analytic value: P(0.5 + U > U') = 1 - 0.5**2 / 2 = 0.875 for U, U' uniform on [0, 1).
    fine = roc_curve(scores, truths)["auc"]
    flat_truth = np.concatenate([t.ravel() for t in truths])
    exact = roc_auc_score(flat_truth, np.concatenate([s.ravel() for s in scores]))
    assert fine == pytest.approx(exact, abs=2e-3)
    assert exact == pytest.approx(0.875, abs=0.02)


def test_roc_auc_of_perfect_and_random_scores():
    truth = np.zeros((1, 1000), bool)
    truth[0, 500:] = True
    perfect = roc_curve([truth.astype(float)], [truth])
    assert perfect["auc"] == pytest.approx(1.0)
    rng = np.random.default_rng(1)
    noise = roc_curve([rng.random((1, 1000))], [truth])
    assert noise["auc"] == pytest.approx(0.5, abs=0.06)


def test_thesis_measures_hand_worked_and_not_the_kit_fpr():
    # Image 1: 100 vegetation pixels, TP 80, FP 20, TN 900; image 2: TP 90, FN 10, FP 45, TN 855.
    images = [
        {"tp": 80, "fp": 20, "tn": 900, "fn": 20},
        {"tp": 90, "fp": 45, "tn": 855, "fn": 10},
    ]
    thesis = thesis_measures(images)
    assert thesis["thesis_tp_percent"] == pytest.approx(85.0)  # (80 + 90) / 2
    assert thesis["thesis_fp_percent"] == pytest.approx(32.5)  # (20 + 45) / 2, % of vegetation
    assert thesis["thesis_fp_tp"] == pytest.approx(32.5 / 85.0)
    assert thesis["thesis_peak_fp_tp"] == pytest.approx(0.5)  # 45 / 90 > 20 / 80
    # The kit's FPR counts the true negatives: the same images give 6.5 %, not 32.5 %.
    fprs = [metrics_from_counts(image)["fpr"] for image in images]
    assert np.mean(fprs) == pytest.approx((20 / 920 + 45 / 900) / 2)


@pytest.mark.parametrize(
    ("true_percent", "false_percent", "ratio"),
    [(81.12, 25.00, 0.3082), (92.35, 39.72, 0.4301), (74.00, 9.00, 0.1216), (76.31, 14.49, 0.1899)],
)
def test_thesis_ratio_column_of_table_21_is_false_over_true_percent(
    true_percent, false_percent, ratio
):
    """Table 21 (line ~5050): each row's "Ratio FP/TP" is its False % / True % to 4 digits, which
    holds when both percentages share a denominator (FP / (TP + FN) and TP / (TP + FN))."""
    vegetation = 10_000
    image = {
        "tp": round(true_percent * 100),
        "fn": vegetation - round(true_percent * 100),
        "fp": round(false_percent * 100),
    }
    thesis = thesis_measures([image])
    assert thesis["thesis_tp_percent"] == pytest.approx(true_percent)
    assert thesis["thesis_fp_percent"] == pytest.approx(false_percent)
    assert round(thesis["thesis_fp_tp"], 4) == ratio


def test_thesis_measures_leave_out_images_without_vegetation():
    images = [{"tp": 0, "fp": 5, "fn": 0}, {"tp": 50, "fp": 10, "fn": 50}]
    thesis = thesis_measures(images)
    assert thesis["thesis_tp_percent"] == pytest.approx(50.0)
    assert thesis["thesis_peak_fp_tp"] == pytest.approx(0.2)
    assert math.isnan(thesis_measures([{"tp": 0, "fp": 3, "fn": 0}])["thesis_tp_percent"])
    with pytest.raises(ValueError, match="no images"):
        thesis_measures([])
    with pytest.raises(ValueError, match="lacks the counts"):
        thesis_measures([{"tp": 1}])
