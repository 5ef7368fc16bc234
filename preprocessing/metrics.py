"""Pixel metrics of a vegetation mask against ground truth, per image and pooled, and ROC curves.

Definitions (``../shared/GUIDE.md``), with TP, FP, TN, FN counted over the valid pixels:

- ``tpr`` (recall, sensitivity) = TP / (TP + FN)
- ``fpr`` = FP / (FP + TN)
- ``precision`` = TP / (TP + FP)
- ``iou`` (Jaccard) = TP / (TP + FP + FN)
- ``f1`` (Dice) = 2 TP / (2 TP + FP + FN)
- ``fp_tp`` = FP / TP, the dissertation's ratio of false to true detections

Beside them, the dissertation's own measures of Table 21 (line ~5040-5060), which are *not* the
kit's TPR/FPR (:func:`thesis_measures`; the kit's ``fpr`` has the true negatives in its
denominator, which vegdetect_IRR.m never counts):

- ``thesis_tp_percent``: mean over images of 100 TP / (TP + FN), the "True % Positive";
- ``thesis_fp_percent``: mean over images of 100 FP / (TP + FN), the "False % Positive", false
  detections as a share of the ground-truth vegetation area. The thesis does not state this
  denominator; it is the one under which every row of Table 21 has "Ratio FP/TP" = False % /
  True % (25.00 / 81.12 = 0.3082, 9.00 / 74.00 = 0.1216, ...), i.e. FP / TP;
- ``thesis_fp_tp``: ``thesis_fp_percent / thesis_tp_percent``, Table 21's "Ratio FP/TP";
- ``thesis_peak_fp_tp``: the largest per-image FP / TP, Table 21's "Peak FP/TP".

A ratio whose numerator and denominator are both 0 is ``nan`` (undefined, e.g. the TPR of an image
with no vegetation); ``fp_tp`` is ``inf`` when TP = 0 and FP > 0. "Pooled" metrics sum the counts
over all images first and take the ratios once (every pixel weighs the same); they are not the
mean of per-image ratios.

NumPy only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

METRIC_NAMES = ("tpr", "fpr", "precision", "iou", "f1", "fp_tp")
COUNT_NAMES = ("tp", "fp", "tn", "fn")
THESIS_MEASURE_NAMES = (
    "thesis_tp_percent",
    "thesis_fp_percent",
    "thesis_fp_tp",
    "thesis_peak_fp_tp",
)


def _as_mask(mask: np.ndarray, what: str) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"{what} must be a (H, W) mask, got shape {mask.shape}")
    if mask.dtype == bool:
        return mask
    if not (np.issubdtype(mask.dtype, np.integer) or np.issubdtype(mask.dtype, np.floating)):
        raise TypeError(f"{what} must be a boolean or numeric (H, W) array, got dtype {mask.dtype}")
    return mask != 0


def confusion_counts(
    pred: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None
) -> dict[str, int]:
    """Count true/false positives/negatives of a predicted mask.

    Parameters
    ----------
    pred, truth : (H, W) bool ndarray
        Predicted and ground-truth vegetation masks (True = vegetation). Numeric arrays are
        accepted and read as ``!= 0`` (the scene-mask convention: non-zero = vegetation).
    valid : (H, W) bool ndarray, optional
        Pixels to count (e.g. inside the O-D donut); all pixels when None.

    Returns
    -------
    dict with int ``tp``, ``fp``, ``tn``, ``fn``.

    Raises
    ------
    ValueError
        A mask that is not 2-D, or masks of different shapes.

    Examples
    --------
    >>> confusion_counts(np.array([[1, 1, 0, 0]]), np.array([[1, 0, 1, 0]]))
    {'tp': 1, 'fp': 1, 'tn': 1, 'fn': 1}
    """
    pred = _as_mask(pred, "pred")
    truth = _as_mask(truth, "truth")
    if pred.shape != truth.shape:
        raise ValueError(
            f"pred has shape {pred.shape} but truth has shape {truth.shape}; "
            "compare masks of the same image size"
        )
    if valid is not None:
        valid = _as_mask(valid, "valid")
        if valid.shape != pred.shape:
            raise ValueError(f"valid has shape {valid.shape}, expected {pred.shape}")
        pred = pred[valid]
        truth = truth[valid]
    tp = int(np.count_nonzero(pred & truth))
    fp = int(np.count_nonzero(pred & ~truth))
    fn = int(np.count_nonzero(~pred & truth))
    tn = int(pred.size - tp - fp - fn)
    return {"tp": tp, "fp": fp, "tn": tn, "fn": fn}


def _ratio(numerator: float, denominator: float) -> float:
    if denominator == 0:
        return float("nan") if numerator == 0 else float("inf")
    return float(numerator) / float(denominator)


def metrics_from_counts(counts: dict[str, int]) -> dict[str, float]:
    """TPR, FPR, precision, IoU, F1 and FP/TP from confusion counts.

    Parameters
    ----------
    counts : dict with ``tp``, ``fp``, ``tn``, ``fn`` (non-negative).

    Returns
    -------
    dict of float ``tpr``, ``fpr``, ``precision``, ``iou``, ``f1``, ``fp_tp`` (fractions, not
    percent). A 0/0 gives ``nan``; ``fp_tp`` with TP = 0 < FP gives ``inf``.

    Raises
    ------
    ValueError
        A missing or negative count.

    Examples
    --------
    >>> m = metrics_from_counts({"tp": 3, "fp": 1, "tn": 4, "fn": 1})
    >>> m["tpr"], m["fpr"], m["iou"], m["fp_tp"]
    (0.75, 0.2, 0.6, 0.3333333333333333)
    """
    missing = [name for name in COUNT_NAMES if name not in counts]
    if missing:
        raise ValueError(f"counts lacks {missing}; expected keys {list(COUNT_NAMES)}")
    tp, fp, tn, fn = (counts[name] for name in COUNT_NAMES)
    if min(tp, fp, tn, fn) < 0:
        raise ValueError(f"counts must be non-negative, got {dict(counts)}")
    return {
        "tpr": _ratio(tp, tp + fn),
        "fpr": _ratio(fp, fp + tn),
        "precision": _ratio(tp, tp + fp),
        "iou": _ratio(tp, tp + fp + fn),
        "f1": _ratio(2 * tp, 2 * tp + fp + fn),
        "fp_tp": _ratio(fp, tp),
    }


def _check_lists(preds: Sequence, truths: Sequence, valids: Sequence | None) -> None:
    if len(preds) != len(truths):
        raise ValueError(f"{len(preds)} predicted masks but {len(truths)} ground-truth masks")
    if len(preds) == 0:
        raise ValueError("no masks given; pass at least one (pred, truth) pair")
    if valids is not None and len(valids) != len(preds):
        raise ValueError(f"{len(valids)} valid masks for {len(preds)} images")


def per_image_metrics(
    preds: Sequence[np.ndarray],
    truths: Sequence[np.ndarray],
    valids: Sequence[np.ndarray | None] | None = None,
) -> list[dict[str, float]]:
    """Metrics of each image separately.

    Parameters
    ----------
    preds, truths : sequences of (H_i, W_i) bool ndarray, same length
    valids : optional sequence of (H_i, W_i) bool ndarray or None

    Returns
    -------
    list of dicts, one per image, with the counts (``tp``, ``fp``, ``tn``, ``fn``) and the metrics
    of :func:`metrics_from_counts`.
    """
    _check_lists(preds, truths, valids)
    valids = valids if valids is not None else [None] * len(preds)
    results = []
    for pred, truth, valid in zip(preds, truths, valids, strict=True):
        counts = confusion_counts(pred, truth, valid)
        results.append({**counts, **metrics_from_counts(counts)})
    return results


def pooled_metrics(
    preds: Sequence[np.ndarray],
    truths: Sequence[np.ndarray],
    valids: Sequence[np.ndarray | None] | None = None,
) -> dict[str, float]:
    """Metrics of all pixels of all images together (counts summed, then ratios).

    Parameters
    ----------
    preds, truths : sequences of (H_i, W_i) bool ndarray, same length
    valids : optional sequence of (H_i, W_i) bool ndarray or None

    Returns
    -------
    dict with the summed counts and the metrics of :func:`metrics_from_counts`.

    Examples
    --------
    >>> a = np.array([[True, False]]); b = np.array([[True, True]])
    >>> pooled_metrics([a, b], [a, a])["fp_tp"]
    0.5
    """
    per_image = per_image_metrics(preds, truths, valids)
    total = {name: sum(image[name] for image in per_image) for name in COUNT_NAMES}
    return {**total, **metrics_from_counts(total)}


def thesis_measures(per_image: Sequence[dict[str, float]]) -> dict[str, float]:
    """The dissertation's Table 21 measures over a set of images (see the module docstring).

    Parameters
    ----------
    per_image : sequence of dicts with the counts ``tp``, ``fp``, ``fn`` of each image (e.g.
        :func:`per_image_metrics`). Images without ground-truth vegetation (TP + FN = 0) have no
        percentages and are left out of the means (and of the peak when TP = 0).

    Returns
    -------
    dict of float ``thesis_tp_percent``, ``thesis_fp_percent`` (percent), ``thesis_fp_tp``,
    ``thesis_peak_fp_tp`` (ratios); ``nan`` when no image has ground-truth vegetation.

    Raises
    ------
    ValueError
        No images, or an image without the counts.

    Examples
    --------
    Two images, 100 vegetation pixels each: TP 80 / FP 20 and TP 90 / FP 45.

    >>> m = thesis_measures([{"tp": 80, "fp": 20, "fn": 20}, {"tp": 90, "fp": 45, "fn": 10}])
    >>> m["thesis_tp_percent"], m["thesis_fp_percent"], m["thesis_peak_fp_tp"]
    (85.0, 32.5, 0.5)
    >>> round(m["thesis_fp_tp"], 4)
    0.3824
    """
    if len(per_image) == 0:
        raise ValueError("no images given; pass one dict of counts per image")
    tp_percent, fp_percent, ratios = [], [], []
    for number, image in enumerate(per_image):
        missing = [name for name in ("tp", "fp", "fn") if name not in image]
        if missing:
            raise ValueError(f"image {number} lacks the counts {missing}")
        vegetation = image["tp"] + image["fn"]
        if vegetation > 0:
            tp_percent.append(100.0 * image["tp"] / vegetation)
            fp_percent.append(100.0 * image["fp"] / vegetation)
        if image["tp"] > 0:
            ratios.append(image["fp"] / image["tp"])
    if not tp_percent:
        nan = float("nan")
        return dict.fromkeys(THESIS_MEASURE_NAMES, nan)
    tp_mean, fp_mean = float(np.mean(tp_percent)), float(np.mean(fp_percent))
    return {
        "thesis_tp_percent": tp_mean,
        "thesis_fp_percent": fp_mean,
        "thesis_fp_tp": _ratio(fp_mean, tp_mean),
        "thesis_peak_fp_tp": float(max(ratios)) if ratios else float("nan"),
    }


def roc_curve(
    scores_list: Sequence[np.ndarray],
    truths_list: Sequence[np.ndarray],
    thresholds: np.ndarray | None = None,
    valids: Sequence[np.ndarray | None] | None = None,
) -> dict[str, np.ndarray]:
    """ROC curve of a score thresholded as ``score > t``, pooled over the pixels of all images.

    Parameters
    ----------
    scores_list : sequence of (H_i, W_i) float ndarray
        A method's per-pixel score (e.g. the MNDVI index); larger = more vegetation-like.
        Non-finite scores (-inf, nan) never count as detections.
    truths_list : sequence of (H_i, W_i) bool ndarray
    thresholds : (T,) float ndarray, optional
        Thresholds to evaluate. Default: 256 evenly spaced values from just below the smallest
        finite score to the largest, so the curve runs from (1, 1) to (0, 0).
    valids : optional sequence of (H_i, W_i) bool ndarray or None

    Returns
    -------
    dict with ``thresholds`` (T,) ascending, ``tpr`` (T,), ``fpr`` (T,) float64 and ``auc``
    (float, trapezoidal area under TPR(FPR); nan when a class has no pixels).

    Notes
    -----
    O(N log T) for N pixels: each pixel's rank among the thresholds is found once
    (``np.searchsorted``) and the counts above every threshold come from one cumulative sum.
    """
    _check_lists(scores_list, truths_list, valids)
    valids = valids if valids is not None else [None] * len(scores_list)
    if thresholds is None:
        finite_values = [np.asarray(s)[np.isfinite(s)] for s in scores_list]
        finite_values = [v for v in finite_values if v.size]
        if not finite_values:
            raise ValueError("no finite scores: cannot choose ROC thresholds")
        low = min(float(v.min()) for v in finite_values)
        high = max(float(v.max()) for v in finite_values)
        span = max(high - low, 1e-12)
        thresholds = np.linspace(low - 1e-6 * span, high, 256)
    thresholds = np.sort(np.asarray(thresholds, dtype=np.float64).ravel())
    total = {"tp": np.zeros(thresholds.size, np.int64), "fp": np.zeros(thresholds.size, np.int64)}
    positives = negatives = 0
    for scores, truth, valid in zip(scores_list, truths_list, valids, strict=True):
        counts = roc_counts(scores, truth, thresholds, valid)
        total["tp"] += counts["tp"]
        total["fp"] += counts["fp"]
        positives += counts["positives"]
        negatives += counts["negatives"]
    return roc_from_counts(thresholds, total["tp"], total["fp"], positives, negatives)


def roc_counts(
    scores: np.ndarray,
    truth: np.ndarray,
    thresholds: np.ndarray,
    valid: np.ndarray | None = None,
) -> dict:
    """Detections of one image at every threshold, for pooling ROC curves image by image.

    Parameters
    ----------
    scores : (H, W) float ndarray; non-finite scores are never detections
    truth : (H, W) bool ndarray
    thresholds : (T,) float ndarray, ascending
    valid : (H, W) bool ndarray, optional

    Returns
    -------
    dict with ``tp`` (T,) and ``fp`` (T,) int64 counts of ``score > t``, and int ``positives``,
    ``negatives`` (pixels of each class).
    """
    scores = np.asarray(scores, dtype=np.float64)
    truth = _as_mask(truth, "truth")
    if scores.shape != truth.shape:
        raise ValueError(f"scores have shape {scores.shape} but truth has {truth.shape}")
    if valid is not None:
        valid = _as_mask(valid, "valid")
        scores, truth = scores[valid], truth[valid]
    scores, truth = scores.ravel(), truth.ravel()
    thresholds = np.asarray(thresholds, dtype=np.float64)
    if np.any(np.diff(thresholds) < 0):
        raise ValueError("thresholds must be sorted ascending")
    # Pixel i is detected at threshold j iff score_i > t_j, i.e. j < rank_i.
    finite = np.isfinite(scores)
    ranks = np.searchsorted(thresholds, np.where(finite, scores, -np.inf), side="left")
    n_thresholds = thresholds.size
    above = np.bincount(ranks[truth], minlength=n_thresholds + 1)
    above_negative = np.bincount(ranks[~truth], minlength=n_thresholds + 1)
    return {
        "tp": np.cumsum(above[::-1])[::-1][1:].astype(np.int64),
        "fp": np.cumsum(above_negative[::-1])[::-1][1:].astype(np.int64),
        "positives": int(truth.sum()),
        "negatives": int(truth.size - truth.sum()),
    }


def roc_from_counts(
    thresholds: np.ndarray, tp: np.ndarray, fp: np.ndarray, positives: int, negatives: int
) -> dict:
    """ROC rates and AUC from pooled detection counts (see :func:`roc_counts`)."""
    n_thresholds = len(thresholds)
    with np.errstate(invalid="ignore", divide="ignore"):
        tpr = tp / positives if positives else np.full(n_thresholds, np.nan)
        fpr = fp / negatives if negatives else np.full(n_thresholds, np.nan)
    if positives and negatives:
        x = np.concatenate([[1.0], fpr, [0.0]])
        y = np.concatenate([[1.0], tpr, [0.0]])
        auc = float(-np.trapezoid(y, x))
    else:
        auc = float("nan")
    return {"thresholds": np.asarray(thresholds), "tpr": tpr, "fpr": fpr, "auc": auc}
