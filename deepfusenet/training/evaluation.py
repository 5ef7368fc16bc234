"""Classification metrics of a stage on the test split (what ``metrics.json`` holds per stage).

Image-level vegetation rates: an image is *truly* vegetation when its class is one of
``vegetation_classes``, and *predicted* vegetation when its arg-max class is one of them, so both
rates follow from the confusion matrix (rows = true class, columns = predicted class, both in
``classes`` order):

- ``vegetation_tpr`` = (vegetation images predicted vegetation) / (vegetation images);
- ``vegetation_fpr`` = (non-vegetation images predicted vegetation) / (non-vegetation images).

A 0/0 ratio is NaN (written as null in JSON), never silently 0.
"""

from __future__ import annotations

import numpy as np


def _ratio(numerator: float, denominator: float) -> float:
    return float(numerator) / float(denominator) if denominator else float("nan")


def confusion_matrix(truth: np.ndarray, predicted: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, n_classes) int64 counts; row = true label, column = predicted label."""
    truth = np.asarray(truth, dtype=np.int64).ravel()
    predicted = np.asarray(predicted, dtype=np.int64).ravel()
    if truth.shape != predicted.shape:
        raise ValueError(f"truth {truth.shape} and predictions {predicted.shape} differ in length")
    for name, labels in (("truth", truth), ("predicted", predicted)):
        if labels.size and (labels.min() < 0 or labels.max() >= n_classes):
            raise ValueError(f"{name} labels outside 0..{n_classes - 1}")
    matrix = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(matrix, (truth, predicted), 1)
    return matrix


def metrics_from_confusion(
    confusion: np.ndarray, classes: list[str], vegetation_classes: list[str]
) -> dict:
    """accuracy, per-class precision/recall/F1/support, the matrix, vegetation TPR/FPR.

    Parameters
    ----------
    confusion : (K, K) counts, row = true class, column = predicted class
    classes : the K class names in label order
    vegetation_classes : subset of ``classes`` that count as vegetation
    """
    confusion = np.asarray(confusion, dtype=np.int64)
    k = len(classes)
    if confusion.shape != (k, k):
        raise ValueError(f"confusion matrix {confusion.shape} does not match {k} classes")
    unknown = sorted(set(vegetation_classes) - set(classes))
    if unknown:
        raise ValueError(f"vegetation classes {unknown} are not among the classes {classes}")
    total = confusion.sum()
    per_class = {}
    for index, name in enumerate(classes):
        tp = confusion[index, index]
        precision = _ratio(tp, confusion[:, index].sum())
        recall = _ratio(tp, confusion[index, :].sum())
        f1 = (
            2 * precision * recall / (precision + recall)
            if np.isfinite(precision) and np.isfinite(recall) and precision + recall > 0
            else (0.0 if precision == 0 or recall == 0 else float("nan"))
        )
        per_class[name] = {
            "precision": precision,
            "recall": recall,
            "f1": float(f1),
            "support": int(confusion[index, :].sum()),
        }
    veg = np.array([name in vegetation_classes for name in classes])
    veg_predicted_veg = confusion[np.ix_(veg, veg)].sum()
    non_predicted_veg = confusion[np.ix_(~veg, veg)].sum()
    return {
        "accuracy": _ratio(np.trace(confusion), total),
        "per_class": per_class,
        "confusion_matrix": confusion.tolist(),
        "confusion_matrix_order": list(classes),
        "confusion_matrix_axes": "rows = true class, columns = predicted class",
        "vegetation_classes": list(vegetation_classes),
        "vegetation_tpr": _ratio(veg_predicted_veg, confusion[veg, :].sum()),
        "vegetation_fpr": _ratio(non_predicted_veg, confusion[~veg, :].sum()),
        "vegetation_decision": "image is vegetation when its arg-max class is a vegetation class",
        "n_images": int(total),
    }


def evaluate_probabilities(
    probabilities: np.ndarray, labels: np.ndarray, classes: list[str], vegetation_classes: list[str]
) -> dict:
    """:func:`metrics_from_confusion` of softmax outputs (N, K) against integer labels (N,)."""
    probabilities = np.asarray(probabilities, dtype=np.float32)
    predicted = np.argmax(probabilities, axis=1)
    confusion = confusion_matrix(labels, predicted, len(classes))
    return metrics_from_confusion(confusion, classes, vegetation_classes)
