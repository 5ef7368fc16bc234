"""A bottleneck head started as the linear probe: its softmax is the probe's predict_proba."""

from __future__ import annotations

import numpy as np
import pytest

from deepfusenet.models.bottleneck import Head, build_top_model, set_feature_norm
from deepfusenet.models.probe_head import init_head_from_probe
from deepfusenet.training.linear_probe import (
    fit_linear_probe,
    fit_probe_weights,
    global_average_pool,
)

#: the CWFID features at 64 px: (2, 2, 512) per pair from VGG16's block5_pool
SHAPE = (2, 2, 512)


def features(n_classes: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Conv-like features: non-negative, channels of very different scales (the HED VGG16's
    reach the hundreds), a class signal in a few channels."""
    rng = np.random.default_rng(seed)
    labels = np.arange(n) % n_classes
    scale = rng.uniform(0.1, 300.0, SHAPE[-1])
    values = rng.gamma(2.0, 1.0, (n, *SHAPE)) * scale
    values[..., : 4 * n_classes] += (
        2.0
        * scale[: 4 * n_classes]
        * np.repeat(np.eye(n_classes), 4, axis=1)[labels][:, None, None, :]
    )
    return values.astype(np.float32), labels


def probe_model(n_classes: int):
    """A probe fitted on features(); its sklearn model kept for predict_proba."""
    from sklearn.linear_model import LogisticRegression

    train, labels = features(n_classes, 90, seed=n_classes)
    test, test_labels = features(n_classes, 40, seed=10 + n_classes)
    classes = [f"c{i}" for i in range(n_classes)]
    result = fit_linear_probe(
        (global_average_pool(train), labels), (global_average_pool(test), test_labels), classes,
        classes[1:], val=(global_average_pool(test), test_labels),
    )  # fmt: skip
    weights = fit_probe_weights((global_average_pool(train), labels), result["C"], n_classes)
    pooled = (global_average_pool(train) - weights.mean) / weights.std
    sklearn = LogisticRegression(C=result["C"], max_iter=2000, random_state=0).fit(pooled, labels)
    return train, test, weights, sklearn


@pytest.mark.parametrize("n_classes", [2, 3])
@pytest.mark.parametrize(("pooling", "feature_norm"), [("gap", True), ("gap", False),
                                                        ("flatten", True)])  # fmt: skip
def test_the_initialised_head_is_the_probe(n_classes, pooling, feature_norm):
    train, test, weights, sklearn = probe_model(n_classes)
    model = build_top_model(SHAPE, n_classes, "thermal", pooling, feature_norm)
    if feature_norm:  # per-pixel statistics, so its std is not the probe's pooled one
        set_feature_norm(model, "thermal", train)
    head = Head.of(model, "thermal")
    before = head.fc1.get_weights()[0][:, 2 * n_classes :].copy()
    init_head_from_probe(model, "thermal", weights.mean, weights.std, weights.coef,
                         weights.intercept)  # fmt: skip
    expected = sklearn.predict_proba((global_average_pool(test) - weights.mean) / weights.std)
    np.testing.assert_allclose(model.predict(test, verbose=0), expected, atol=1e-4)
    # the 2K carried units aside, fc1 keeps its random start, with no weight into predictions
    np.testing.assert_array_equal(head.fc1.get_weights()[0][:, 2 * n_classes :], before)
    assert not head.predictions.get_weights()[0][2 * n_classes :].any()


def test_a_probe_that_does_not_fit_the_head_is_refused():
    _, _, weights, _ = probe_model(3)
    model = build_top_model((2, 2, 256), 3, "visual", "gap")
    with pytest.raises(ValueError, match="does not fit the head visual_fc1"):
        init_head_from_probe(model, "visual", weights.mean, weights.std, weights.coef,
                             weights.intercept)  # fmt: skip
