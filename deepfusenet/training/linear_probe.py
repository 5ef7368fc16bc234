"""The linear-probe baseline of a run: logistic regression on pooled frozen conv-base features.

Every trained stage should beat a linear classifier of the features it starts from (issue 14), so
each run also fits one: the frozen conv base's features of each split (the bottleneck stage's
cached features, :meth:`deepfusenet.training.trainer.Training.frozen_base_features`) are
globally average-pooled, ``(N, H, W, C) -> (N, C)``, standardised with the training split's mean
and standard deviation, and a multinomial logistic regression (scikit-learn, L2) is trained on
the training split for each inverse regularisation strength ``C`` of :data:`C_GRID`. The ``C`` of
highest validation accuracy is kept (ties: lower validation log-loss, then the smaller ``C``);
the probe is trained on the training split only, as the stages are, and scored on the test split.

Three probes: ``visual`` and ``thermal`` (one stream's pooled features) and ``concatenated``
(both streams' pooled features side by side, the fusion stages' counterpart). Each reports test
accuracy and the image-level vegetation TPR/FPR of :mod:`deepfusenet.training.evaluation` (an
image is vegetation when its arg-max class is one of the run's vegetation classes).

A run without a validation split cannot choose ``C``: then :data:`DEFAULT_C` is used and the
result says so (``c_selection``).

SAFE-CNN does not start from the conv base: its own frozen features are the two sparse encoders'
codes. So the autoencoder stage fits the same three probes on the globally average-pooled codes
(:data:`SAFE_CODES`, in ``metrics.json["linear_probe"]["safe_codes"]``) and SAFE-CNN is compared
with them first, the conv base's ``concatenated`` probe still shown beside it.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from deepfusenet.training.evaluation import confusion_matrix, metrics_from_confusion
from deepfusenet.training.probe_weights import ProbeWeights

#: Inverse L2 regularisation strengths tried on the validation split.
C_GRID = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
#: ``C`` used when there is no validation split to choose it on.
DEFAULT_C = 1.0
#: The probes of a two-stream run, in reporting order.
PROBES = ("visual", "thermal", "concatenated")
MAX_ITERATIONS = 2000
#: metrics.json entries that are no window classifier (the probe itself, the dense segmenter)
NOT_PROBED = ("linear_probe", "segmenter")
FEATURES_NOTE = (
    "global average pool of the frozen conv base's output (the bottleneck stage's features), "
    "standardised on train; L2 logistic regression trained on train, C chosen on val"
)
#: ``metrics.json["linear_probe"]`` key of the probes on the SAFE encoders' frozen codes
SAFE_CODES = "safe_codes"
SAFE_CODES_NOTE = (
    "global average pool of the frozen sparse encoders' codes (the autoencoder stage's "
    "features, SAFE-CNN's input), standardised on train; L2 logistic regression trained on "
    "train, C chosen on val"
)
#: the stages whose own frozen features are the SAFE codes, not the conv base's
SAFE_CODE_STAGES = ("safe_cnn",)
#: how a console line names the conv base's probes beside a SAFE stage
CONV_BASE = "conv_base"


def global_average_pool(features: np.ndarray) -> np.ndarray:
    """Mean over the spatial axes: ``(N, H, W, C)`` (or ``(N, C)``, returned as is) -> ``(N, C)``.

    Parameters
    ----------
    features : (N, ..., C) ndarray, channels last

    Returns
    -------
    (N, C) float32 ndarray

    Raises
    ------
    ValueError
        ``features`` has fewer than 2 axes.

    Examples
    --------
    >>> global_average_pool(np.arange(8.0).reshape(1, 2, 2, 2)).tolist()
    [[3.0, 4.0]]
    """
    features = np.asarray(features, dtype=np.float32)
    if features.ndim < 2:
        raise ValueError(f"features of shape {features.shape}: expected (N, ..., C), channels last")
    return features.reshape(len(features), -1, features.shape[-1]).mean(axis=1)


def _validated(name: str, features: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, ...]:
    features = np.asarray(features, dtype=np.float64)
    labels = np.asarray(labels).ravel()
    if features.ndim != 2 or len(features) != len(labels) or not len(labels):
        raise ValueError(
            f"linear probe {name}: features {features.shape} and labels {labels.shape} must be "
            "(N, D) and (N,) with the same N > 0"
        )
    if not np.all(np.isfinite(features)):
        raise ValueError(f"linear probe {name}: features hold NaN or infinite values")
    return features, labels.astype(np.int64)


def _standardiser(train: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of each training feature (1 where a feature is constant)."""
    mean, std = train.mean(axis=0), train.std(axis=0)
    return mean, np.where(std > 0, std, 1.0)


def _fit(features: np.ndarray, labels: np.ndarray, c: float, seed: int):
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.linear_model import LogisticRegression

    model = LogisticRegression(C=c, max_iter=MAX_ITERATIONS, random_state=seed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        model.fit(features, labels)
    converged = not any(issubclass(w.category, ConvergenceWarning) for w in caught)
    return model, converged


def _probabilities(model, features: np.ndarray, n_classes: int) -> np.ndarray:
    """(N, n_classes) probabilities; classes absent from training get probability 0."""
    probabilities = np.zeros((len(features), n_classes))
    probabilities[:, model.classes_] = model.predict_proba(features)
    return probabilities


def _log_loss(probabilities: np.ndarray, labels: np.ndarray) -> float:
    picked = probabilities[np.arange(len(labels)), labels]
    return float(-np.mean(np.log(np.clip(picked, 1e-15, 1.0))))


def fit_linear_probe(
    train: tuple[np.ndarray, np.ndarray],
    test: tuple[np.ndarray, np.ndarray],
    classes: Sequence[str],
    vegetation_classes: Sequence[str],
    *,
    val: tuple[np.ndarray, np.ndarray] | None = None,
    c_grid: Sequence[float] = C_GRID,
    seed: int = 0,
) -> dict:
    """Logistic regression on ``(features, labels)`` of train, ``C`` chosen on val, scored on test.

    Parameters
    ----------
    train, test : ``(features (N, D), labels (N,))``, integer labels in ``0..K-1``
    classes : the K class names in label order
    vegetation_classes : the classes counted as vegetation in TPR/FPR
    val : ``(features, labels)`` of the validation split, or None (then ``C`` = :data:`DEFAULT_C`)
    c_grid : the ``C`` values tried (positive)
    seed : ``random_state`` of the solver

    Returns
    -------
    dict
        ``accuracy``, ``vegetation_tpr``, ``vegetation_fpr`` (test), ``C`` (chosen),
        ``c_selection``, ``val_accuracy`` (of the chosen ``C``, None without val),
        ``val_accuracy_by_c``, ``converged``, ``n_features``, ``n_train``, ``confusion_matrix``
        (rows = true class, columns = predicted, ``classes`` order).

    Raises
    ------
    ValueError
        Features and labels of different length, non-finite features, labels outside
        ``0..K-1``, fewer than 2 classes in train, features of different width per split, an
        empty or non-positive ``c_grid``.
    """
    k = len(classes)
    x_train, y_train = _validated("train", *train)
    x_test, y_test = _validated("test", *test)
    splits = [("train", y_train), ("test", y_test)]
    if val is not None:
        x_val, y_val = _validated("val", *val)
        splits.append(("val", y_val))
    for name, labels in splits:
        if labels.min() < 0 or labels.max() >= k:
            raise ValueError(f"linear probe {name}: labels outside 0..{k - 1} ({k} classes)")
    widths = {x.shape[1] for x in (x_train, x_test, *([x_val] if val is not None else []))}
    if len(widths) != 1:
        raise ValueError(f"linear probe: feature widths differ between splits {sorted(widths)}")
    if len(np.unique(y_train)) < 2:
        raise ValueError("linear probe: the training split holds fewer than 2 classes")
    grid = [float(c) for c in c_grid]
    if not grid or min(grid) <= 0:
        raise ValueError(f"linear probe: c_grid {list(c_grid)} must hold positive values")

    mean, std = _standardiser(x_train)
    x_train, x_test = (x_train - mean) / std, (x_test - mean) / std
    by_c: dict[str, float] = {}
    if val is None:
        chosen, selection = DEFAULT_C, "fixed (no validation split to choose C on)"
        model, converged = _fit(x_train, y_train, chosen, seed)
    else:
        x_val = (x_val - mean) / std
        best = None
        for c in grid:
            model, converged = _fit(x_train, y_train, c, seed)
            probabilities = _probabilities(model, x_val, k)
            accuracy = float(np.mean(probabilities.argmax(axis=1) == y_val))
            by_c[repr(c)] = accuracy
            # higher accuracy, then lower log-loss; strict > keeps the smaller C on a full tie
            rank = (accuracy, -_log_loss(probabilities, y_val))
            if best is None or rank > best[0]:
                best = (rank, c, model, converged)
        _, chosen, model, converged = best
        selection = "highest validation accuracy (ties: lower validation log-loss, smaller C)"
    predicted = _probabilities(model, x_test, k).argmax(axis=1)
    confusion = confusion_matrix(y_test, predicted, k)
    metrics = metrics_from_confusion(confusion, list(classes), list(vegetation_classes))
    return {
        "accuracy": metrics["accuracy"],
        "vegetation_tpr": metrics["vegetation_tpr"],
        "vegetation_fpr": metrics["vegetation_fpr"],
        "C": chosen,
        "c_selection": selection,
        "val_accuracy": by_c.get(repr(chosen)),
        "val_accuracy_by_c": by_c,
        "converged": converged,
        "n_features": int(x_train.shape[1]),
        "n_train": int(len(y_train)),
        "confusion_matrix": metrics["confusion_matrix"],
    }


def fit_probe_weights(
    train: tuple[np.ndarray, np.ndarray], c: float, n_classes: int, seed: int = 0
) -> ProbeWeights:
    """The coefficients of the probe :func:`fit_linear_probe` chose: the same fit, refitted.

    The fit is deterministic (the same features, labels, ``C`` and seed give the same
    coefficients), so the scores of a probe (``metrics.json``) and its weights need not be
    stored together.

    Parameters
    ----------
    train : ``(features (N, D), labels (N,))`` of the training split, as given to
        :func:`fit_linear_probe`
    c : the ``C`` it chose (its result's ``C``)
    n_classes : K, the classes of the run
    seed : its ``seed``

    Returns
    -------
    ProbeWeights : standardiser and K rows of coefficients, ``softmax(logits)`` = the probe's
    probabilities
    """
    features, labels = _validated("train", *train)
    mean, std = _standardiser(features)
    model, _ = _fit((features - mean) / std, labels, float(c), seed)
    return ProbeWeights.from_model(model, mean, std, n_classes)


def _pooled_probe_features(
    features: Mapping[str, Mapping[str, np.ndarray]], splits: Sequence[str]
) -> dict[str, dict[str, np.ndarray]]:
    """``{probe: {split: (N, D) pooled features}}`` of :data:`PROBES`: each stream's globally
    average-pooled features and both side by side (visual first)."""
    pooled = {
        stream: {split: global_average_pool(features[stream][split]) for split in splits}
        for stream in ("visual", "thermal")
    }
    pooled["concatenated"] = {
        split: np.concatenate([pooled["visual"][split], pooled["thermal"][split]], axis=1)
        for split in splits
    }
    return pooled


def probe_coefficients(
    features: Mapping[str, Mapping[str, np.ndarray]],
    train_labels: np.ndarray,
    probes: Mapping[str, dict],
    names: Sequence[str],
    n_classes: int,
    seed: int = 0,
) -> dict[str, ProbeWeights]:
    """The coefficients of the probes ``names`` that :func:`linear_probes` fitted.

    Parameters
    ----------
    features : what was given to :func:`linear_probes` (its ``train`` split is used)
    train_labels : (N,) the training split's integer labels
    probes : :func:`linear_probes`' result (each probe's chosen ``C``)
    names : which of :data:`PROBES` to return
    n_classes, seed : K, and the ``seed`` given to :func:`linear_probes`

    Returns
    -------
    ``{name: fit_probe_weights(...)}`` on the same pooled features as the probe's own fit.
    """
    pooled = _pooled_probe_features(features, ["train"])
    return {
        name: fit_probe_weights(
            (pooled[name]["train"], train_labels), probes[name]["C"], n_classes, seed=seed
        )
        for name in names
    }


def linear_probes(
    features: Mapping[str, Mapping[str, np.ndarray]],
    labels: Mapping[str, np.ndarray],
    classes: Sequence[str],
    vegetation_classes: Sequence[str],
    *,
    c_grid: Sequence[float] = C_GRID,
    seed: int = 0,
    features_note: str = FEATURES_NOTE,
) -> dict:
    """The ``visual``, ``thermal`` and ``concatenated`` probes of a two-stream run.

    Parameters
    ----------
    features : ``{stream: {split: (N, ..., C) features}}`` for streams ``visual`` and
        ``thermal`` and splits ``train``, ``test`` (and ``val``); pooled by
        :func:`global_average_pool`
    labels : ``{split: (N,) integer labels}``
    classes, vegetation_classes, c_grid, seed : as :func:`fit_linear_probe`
    features_note : what the features are, stored as ``features`` (:data:`FEATURES_NOTE` for
        the conv base, :data:`SAFE_CODES_NOTE` for the SAFE encoders' codes)

    Returns
    -------
    dict : ``{probe: fit_linear_probe(...)}`` for the probes of :data:`PROBES`, plus ``features``
    (``features_note``) and ``c_grid``; what ``metrics.json["linear_probe"]`` (and its
    ``safe_codes``) holds.

    Raises
    ------
    ValueError
        A stream or split missing (``train`` and ``test`` are required), or see
        :func:`fit_linear_probe`.
    """
    missing = [s for s in ("visual", "thermal") if s not in features]
    splits = [s for s in ("train", "val", "test") if s in labels]
    if missing or not {"train", "test"} <= set(splits):
        raise ValueError(
            f"linear probes need visual and thermal features of train and test; missing streams "
            f"{missing}, splits given {splits}"
        )
    pooled = _pooled_probe_features(features, splits)
    result = {}
    for probe in PROBES:
        data = {split: (pooled[probe][split], labels[split]) for split in splits}
        result[probe] = fit_linear_probe(
            data["train"],
            data["test"],
            classes,
            vegetation_classes,
            val=data.get("val"),
            c_grid=c_grid,
            seed=seed,
        )
    result["features"] = features_note
    result["c_grid"] = [float(c) for c in c_grid]
    return result


def probe_of_stage(name: str) -> str:
    """The probe a trained model is compared with: its stream's, or ``concatenated`` for fusion.

    Examples
    --------
    >>> probe_of_stage("finetune_thermal"), probe_of_stage("deepfusenet")
    ('thermal', 'concatenated')
    """
    for stream in ("visual", "thermal"):
        if name.endswith(f"_{stream}"):
            return stream
    return "concatenated"


def probe_text(probes: Mapping[str, Mapping], probe: str, source: str | None = None) -> str:
    """``linear probe visual 0.812 (TPR 0.900, FPR 0.100, C 0.01)`` for a console line.

    ``source`` names the features in the text (``linear probe safe_codes concatenated ...``).
    """
    result = probes[probe]
    named = f"{source} {probe}" if source else probe
    return (
        f"linear probe {named} {result['accuracy']:.3f} (TPR {result['vegetation_tpr']:.3f}, "
        f"FPR {result['vegetation_fpr']:.3f}, C {result['C']:g})"
    )


def _probes_of(probes: Mapping[str, Mapping], source: str | None) -> Mapping[str, Mapping]:
    """The probe results of ``source`` (:func:`stage_probes`): the SAFE codes' or the conv base's."""
    return probes[SAFE_CODES] if source == SAFE_CODES else probes


def stage_probes(probes: Mapping[str, Mapping], name: str) -> list[tuple[str | None, str]]:
    """The probes a stage is shown beside, its own frozen features' first: ``[(source, probe)]``.

    ``source`` None = the conv base's probes (``probes[probe]``); :data:`SAFE_CODES` = the
    SAFE encoders' (``probes["safe_codes"][probe]``). A SAFE stage gets its codes' probe and
    then the conv base's, named :data:`CONV_BASE`. Only probes that ``probes`` holds are listed
    (the code probes exist once the autoencoder stage has fitted them).

    Examples
    --------
    >>> probes = {"concatenated": {}, "visual": {}, "safe_codes": {"concatenated": {}}}
    >>> stage_probes(probes, "safe_cnn")
    [('safe_codes', 'concatenated'), ('conv_base', 'concatenated')]
    >>> stage_probes(probes, "bottleneck_visual"), stage_probes(probes, "finetune_thermal")
    ([(None, 'visual')], [])
    """
    probe = probe_of_stage(name)
    sources = [SAFE_CODES, CONV_BASE] if name in SAFE_CODE_STAGES else [None]
    return [
        (source, probe)
        for source in sources
        if (source != SAFE_CODES or SAFE_CODES in probes) and probe in _probes_of(probes, source)
    ]


def stage_probe_text(probes: Mapping[str, Mapping], name: str) -> str:
    """What a stage's console line shows beside its test accuracy (see :func:`stage_probes`)."""
    return "; ".join(
        probe_text(_probes_of(probes, source), probe, source)
        for source, probe in stage_probes(probes, name)
    )


def summary_lines(metrics: Mapping[str, Mapping]) -> list[str]:
    """Console lines: each classifier stage's test accuracy beside its linear probe's.

    Parameters
    ----------
    metrics : a run's metrics (``metrics.json``), with ``linear_probe``

    Returns
    -------
    list of str: one per conv-base probe, one per SAFE-code probe (when recorded), then one per
    stage holding ``accuracy``, its own features' probe first (empty without probes)
    """
    probes = metrics.get("linear_probe")
    if not probes:
        return []
    lines = [f"  {probe_text(probes, probe)}" for probe in PROBES if probe in probes]
    if SAFE_CODES in probes:
        lines += [f"  {probe_text(probes[SAFE_CODES], p, SAFE_CODES)}" for p in PROBES]
    for name, stage in metrics.items():
        if name in NOT_PROBED or not isinstance(stage, Mapping) or "accuracy" not in stage:
            continue
        beside = []
        for source, probe in stage_probes(probes, name):
            accuracy = _probes_of(probes, source)[probe]["accuracy"]
            named = f"{source} {probe}" if source else probe
            margin = stage["accuracy"] - accuracy
            beside.append(f"vs linear probe {named} {accuracy:.3f} ({margin:+.3f})")
        if beside:
            lines.append(f"  {name}: test accuracy {stage['accuracy']:.3f} " + ", ".join(beside))
    return lines
