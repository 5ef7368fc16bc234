"""The fitted probe's coefficients: K rows that give sklearn's predict_proba, saved and reloaded."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import LogisticRegression

from deepfusenet.training.probe_weights import (
    ABSENT_CLASS_LOGIT,
    ProbeWeights,
    load_probe_weights,
    save_probe_weights,
)


def fitted(labels: np.ndarray, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(len(labels), 6)) + labels[:, None]
    return LogisticRegression(C=1.0).fit(x, labels), x


@pytest.mark.parametrize("n_classes", [2, 3])
def test_the_logits_softmax_is_predict_proba(n_classes):
    labels = np.arange(30) % n_classes
    model, x = fitted(labels)
    weights = ProbeWeights.from_model(model, np.zeros(6), np.ones(6), n_classes)
    assert weights.coef.shape == (n_classes, 6)
    np.testing.assert_allclose(weights.probabilities(x), model.predict_proba(x), atol=1e-12)


def test_a_class_absent_from_training_gets_a_zero_row_and_the_absent_logit():
    labels = np.array([0, 2] * 10)  # class 1 of 3 never seen
    model, x = fitted(labels)
    weights = ProbeWeights.from_model(model, x.mean(0), x.std(0), 3)
    assert not weights.coef[1].any() and weights.intercept[1] == ABSENT_CLASS_LOGIT
    standardised = (x - x.mean(0)) / x.std(0)
    probabilities = weights.probabilities(x)
    np.testing.assert_allclose(probabilities[:, [0, 2]], model.predict_proba(standardised),
                               atol=1e-6)  # fmt: skip
    assert probabilities[:, 1].max() < 1e-6


def test_saved_weights_load_back_equal_and_a_missing_file_is_named(tmp_path):
    model, x = fitted(np.arange(30) % 3)
    weights = {"visual": ProbeWeights.from_model(model, x.mean(0), x.std(0), 3)}
    path = save_probe_weights(tmp_path / "linear_probe.npz", weights)
    loaded = load_probe_weights(path)
    assert list(loaded) == ["visual"]
    for name in ("mean", "std", "coef", "intercept"):
        np.testing.assert_array_equal(getattr(loaded["visual"], name),
                                      getattr(weights["visual"], name))  # fmt: skip
    assert [p.name for p in tmp_path.iterdir()] == ["linear_probe.npz"]  # no temporary left
    with pytest.raises(ValueError, match="missing.npz: no fitted linear probe weights"):
        load_probe_weights(tmp_path / "missing.npz")
