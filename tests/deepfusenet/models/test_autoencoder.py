"""SAFE: sparse autoencoder shapes, its penalty, training, and SAFE-CNN's inputs."""

from __future__ import annotations

import keras
import numpy as np
import pytest

from deepfusenet.models.autoencoder import (
    build_autoencoder,
    build_safe_cnn,
    compile_autoencoder,
    encoder_from_autoencoder,
    reconstruction_target,
)
from deepfusenet.models.sparsity import kl_sparsity_penalty


def test_autoencoder_shapes_and_code():
    model = build_autoencoder(48, "visual", rho=0.05, beta=1.0, code_input_size=32)
    assert model.input.name == "visual" and model.output.shape[1:] == (32, 32, 3)
    encoder = encoder_from_autoencoder(model, "visual")
    x = np.random.default_rng(0).uniform(0, 255, (2, 48, 48, 3)).astype(np.float32)
    code = np.asarray(encoder(x))
    assert code.shape == (2, 8, 8, 16) and code.min() >= 0 and code.max() <= 1
    assert not any("sparsity" in layer.name for layer in encoder.layers)
    target = reconstruction_target(model, x, batch_size=2)
    assert target.shape == (2, 32, 32, 3) and 0 <= target.min() and target.max() <= 1
    # the model's added loss is eq. 27 on the code
    model(x)
    expected = float(kl_sparsity_penalty(code, 0.05, 1.0))
    assert float(model.losses[0]) == pytest.approx(expected, rel=1e-4)


def test_autoencoder_learns_to_reconstruct_and_sparsify():
    keras.utils.set_random_seed(0)
    rng = np.random.default_rng(0)
    x = np.repeat(rng.uniform(0, 255, (16, 1, 1, 3)), 32, axis=1).repeat(32, axis=2)
    model = compile_autoencoder(
        build_autoencoder(32, "thermal", rho=0.05, beta=0.5, code_input_size=16), learning_rate=3e-3
    )
    target = reconstruction_target(model, x, 8)
    history = model.fit(x, target, batch_size=8, epochs=15, verbose=0)
    assert history.history["loss"][-1] < 0.5 * history.history["loss"][0]
    code = np.asarray(encoder_from_autoencoder(model, "thermal")(x))
    assert code.mean() < 0.3  # pulled from ~0.5 towards rho


def _train(beta: float, epochs: int = 40):
    """A 32 px thermal autoencoder (rho 0.05) on 16 flat colours; scores before/after training."""
    keras.utils.set_random_seed(0)
    rng = np.random.default_rng(0)
    x = np.repeat(rng.uniform(0, 255, (16, 1, 1, 3)), 32, axis=1).repeat(32, axis=2)
    model = compile_autoencoder(
        build_autoencoder(32, "thermal", rho=0.05, beta=beta, code_input_size=16),
        learning_rate=3e-3,
    )
    target = reconstruction_target(model, x, 8)  # the input, as the model sees it
    model.fit(x, target, batch_size=8, epochs=epochs, verbose=0)
    reconstruction_mse = float(np.mean((model.predict(x, verbose=0) - target) ** 2))
    # the best any output that ignores its input can do: the mean image of the set
    mean_image_mse = float(np.mean((target - target.mean(axis=0)) ** 2))
    code = np.asarray(encoder_from_autoencoder(model, "thermal")(x))
    return reconstruction_mse, mean_image_mse, float(code.mean())


def test_sparse_autoencoder_reconstructs_its_input_with_a_sparse_code():
    """Reconstruction and sparsity checked apart; beta = 0 is the control for the sparsity."""
    mse, mean_image_mse, mean_code = _train(beta=0.1)
    # reconstruction: better than any input-ignoring output (measured 0.0696 vs 0.0815)
    assert mse < 0.9 * mean_image_mse
    # sparsity: the mean code activation reaches rho = 0.05 (measured 0.050; 0.50 untrained)
    assert mean_code == pytest.approx(0.05, abs=0.02)

    control_mse, _, control_code = _train(beta=0.0)
    assert control_mse < 0.5 * mean_image_mse  # it reconstructs too (measured 0.017) ...
    assert control_code > 0.3  # ... but without the penalty its code is not sparse (0.66)


def test_safe_cnn_inputs_and_frozen_encoders():
    encoders = [
        encoder_from_autoencoder(build_autoencoder(32, s, code_input_size=16), s)
        for s in ("visual", "thermal")
    ]
    model = build_safe_cnn(*encoders, n_classes=4)
    assert sorted(t.name for t in model.inputs) == ["thermal", "visual"]
    assert model.output.shape[1:] == (4,)
    assert model.trainable_weights
    assert all(
        w.path.startswith("safe_") or w.path.startswith("predictions")
        for w in model.trainable_weights
    )
    x = np.zeros((1, 32, 32, 3), dtype=np.float32)
    probabilities = np.asarray(model({"visual": x, "thermal": x}))
    assert probabilities.sum() == pytest.approx(1.0, abs=1e-5)
