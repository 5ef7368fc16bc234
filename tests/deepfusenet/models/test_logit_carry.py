"""Logits carried through a relu Dense, signed: exact however negative, sources summed."""

from __future__ import annotations

import keras
import numpy as np
import pytest
from keras import layers

from deepfusenet.models.logit_carry import carry_logits

K = 3


def head(inputs: int = 5, units: int = 8):
    """x (None, inputs) -> fc1 Dense relu -> predictions Dense softmax; and its two layers."""
    x = keras.Input(shape=(inputs,))
    fc1 = layers.Dense(units, activation="relu", name="fc1")
    predictions = layers.Dense(K, activation="softmax", name="predictions")
    return keras.Model(x, predictions(fc1(x))), fc1, predictions


def softmax(logits: np.ndarray) -> np.ndarray:
    exp = np.exp(logits - logits.max(axis=1, keepdims=True))
    return exp / exp.sum(axis=1, keepdims=True)


def test_signed_logits_pass_the_relu_exactly_however_negative_they_are():
    model, fc1, predictions = head()
    untouched = fc1.get_weights()[0][:, 2 * K :].copy()
    rng = np.random.default_rng(0)
    kernel, bias = rng.normal(size=(5, K)), np.array([-300.0, 0.0, 250.0])
    carry_logits(fc1, predictions, [(slice(0, 5), kernel, bias)])
    x = rng.normal(size=(6, 5)).astype(np.float32)
    np.testing.assert_allclose(model.predict(x, verbose=0), softmax(x @ kernel + bias), atol=1e-5)
    # the units beyond the 2K carried ones keep their initialisation and add nothing
    np.testing.assert_array_equal(fc1.get_weights()[0][:, 2 * K :], untouched)
    assert not predictions.get_weights()[0][2 * K :].any()


def test_two_sources_are_carried_summed():
    model, fc1, predictions = head(inputs=4, units=4 * K)
    kernels = [np.eye(2, K), 2 * np.eye(2, K)]
    sources = [(slice(0, 2), kernels[0], np.zeros(K)), (slice(2, 4), kernels[1], np.ones(K))]
    carry_logits(fc1, predictions, sources)
    x = np.array([[1.0, 2.0, 0.5, -1.0], [-300.0, 4.0, 0.0, 2.0]], np.float32)
    expected = softmax(x[:, :2] @ kernels[0] + x[:, 2:] @ kernels[1] + 1.0)
    np.testing.assert_allclose(model.predict(x, verbose=0), expected, atol=1e-5)


@pytest.mark.parametrize(
    ("units", "kernel", "message"),
    [
        (5, np.zeros((5, K)), "need 6"),
        (8, np.zeros((4, K)), r"shape \(4, 3\); expected \(5, 3\)"),
    ],
)
def test_what_does_not_fit_is_refused(units, kernel, message):
    _, fc1, predictions = head(units=units)
    with pytest.raises(ValueError, match=message):
        carry_logits(fc1, predictions, [(slice(0, 5), kernel, np.zeros(K))])
