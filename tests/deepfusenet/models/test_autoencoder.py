"""SAFE: sparse autoencoder shapes, its penalty, training, and SAFE-CNN's inputs."""

from __future__ import annotations

import keras
import numpy as np
import pytest

from deepfusenet.models.autoencoder import (
    CODE_NORM_EPSILON,
    build_autoencoder,
    build_safe_cnn,
    compile_autoencoder,
    encoder_from_autoencoder,
    init_safe_cnn_from_probe,
    reconstruction_cost,
    reconstruction_target,
    safe_codes,
    set_code_norm,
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
        build_autoencoder(32, "thermal", rho=0.05, beta=3.0, code_input_size=16), learning_rate=1e-2
    )
    target = reconstruction_target(model, x, 8)
    history = model.fit(x, target, batch_size=8, epochs=15, verbose=0)
    # measured 53.8 -> 28.4 (eq. 25's summed error plus the penalty)
    assert history.history["loss"][-1] < 0.6 * history.history["loss"][0]
    code = np.asarray(encoder_from_autoencoder(model, "thermal")(x))
    assert code.mean() < 0.3  # pulled from ~0.5 towards rho


def _train(beta: float, epochs: int = 40):
    """A 32 px thermal autoencoder (rho 0.05) on 16 flat colours; scores before/after training."""
    keras.utils.set_random_seed(0)
    rng = np.random.default_rng(0)
    x = np.repeat(rng.uniform(0, 255, (16, 1, 1, 3)), 32, axis=1).repeat(32, axis=2)
    model = compile_autoencoder(
        build_autoencoder(32, "thermal", rho=0.05, beta=beta, code_input_size=16),
        learning_rate=1e-2,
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
    mse, mean_image_mse, mean_code = _train(beta=10.0)
    # reconstruction: better than any input-ignoring output (measured 0.0489 vs 0.0815)
    assert mse < 0.9 * mean_image_mse
    # sparsity: the mean code activation reaches rho = 0.05 (measured 0.059; 0.50 untrained)
    assert mean_code == pytest.approx(0.05, abs=0.02)

    control_mse, _, control_code = _train(beta=0.0)
    assert control_mse < 0.5 * mean_image_mse  # it reconstructs too (measured 0.0089) ...
    assert control_code > 0.3  # ... but without the penalty its code is not sparse (0.51)


def test_reconstruction_cost_is_half_the_summed_squared_error_per_example():
    """Eq. 25, not a per-pixel mean: the error of every output counts, per example."""
    rng = np.random.default_rng(1)
    target = rng.uniform(0, 1, (3, 4, 4, 3)).astype(np.float32)
    reconstruction = rng.uniform(0, 1, (3, 4, 4, 3)).astype(np.float32)
    cost = np.asarray(reconstruction_cost(target, reconstruction))
    expected = 0.5 * ((target - reconstruction) ** 2).sum(axis=(1, 2, 3))
    assert cost.shape == (3,)
    np.testing.assert_allclose(cost, expected, rtol=1e-5)


def test_autoencoder_and_safe_cnn_compute_in_float32_under_a_bfloat16_policy():
    """bf16 switches the sparse code off (module docstring), so SAFE stays float32."""
    previous = keras.config.dtype_policy()
    keras.config.set_dtype_policy("mixed_bfloat16")
    try:
        autoencoders = [build_autoencoder(32, s, code_input_size=16) for s in ("visual", "thermal")]
        encoders = [encoder_from_autoencoder(a, a.name.split("_")[1]) for a in autoencoders]
        safe = build_safe_cnn(*encoders, n_classes=3, code_norm=True, probe_skip=True)
    finally:
        keras.config.set_dtype_policy(previous)
    assert keras.config.dtype_policy().name == previous.name
    for model in (autoencoders[0], safe):  # the encoders' layers are the autoencoder's
        layers = [layer for layer in model.layers[2:] if not isinstance(layer, keras.Model)]
        compute = {layer.name: layer.compute_dtype for layer in layers}
        assert len(compute) >= 6 and set(compute.values()) == {"float32"}, compute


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


def test_safe_cnn_code_norm_standardises_the_training_codes():
    encoders = [
        encoder_from_autoencoder(build_autoencoder(32, s, code_input_size=16), s)
        for s in ("visual", "thermal")
    ]
    model = build_safe_cnn(*encoders, n_classes=3, code_norm=True)
    rng = np.random.default_rng(2)
    inputs = {
        s: rng.uniform(0, 255, (6, 32, 32, 3)).astype(np.float32) for s in ("visual", "thermal")
    }
    codes = safe_codes(model, inputs, batch_size=3)
    assert codes.shape == (6, 4, 4, 32)
    set_code_norm(model, codes)
    normed = np.asarray(keras.Model(model.input, model.get_layer("safe_code_norm").output)(inputs))
    flat, raw = normed.reshape(-1, normed.shape[-1]), codes.reshape(-1, codes.shape[-1])
    expected = (raw - raw.mean(axis=0)) / np.sqrt(raw.var(axis=0) + CODE_NORM_EPSILON)
    np.testing.assert_allclose(flat, expected, atol=2e-3)
    # the untrained codes vary little (variances ~1e-4), yet come out near unit variance
    assert raw.var(axis=0).max() < 2e-3 and flat.var(axis=0).min() > 0.85
    assert "safe_code_norm" not in {w.path.split("/")[0] for w in model.trainable_weights}


def test_safe_cnn_started_from_the_probe_of_its_codes_gives_the_probes_probabilities():
    """The folded probe through code_norm and safe_fc1's relu: SAFE-CNN = predict_proba."""
    from sklearn.linear_model import LogisticRegression

    keras.utils.set_random_seed(3)
    encoders = [
        encoder_from_autoencoder(build_autoencoder(32, s, code_input_size=16), s)
        for s in ("visual", "thermal")
    ]
    model = build_safe_cnn(*encoders, n_classes=3, code_norm=True, probe_skip=True)
    rng = np.random.default_rng(4)
    inputs = {
        s: rng.uniform(0, 255, (30, 32, 32, 3)).astype(np.float32) for s in ("visual", "thermal")
    }
    labels = np.arange(30) % 3
    codes = safe_codes(model, inputs, batch_size=10)
    set_code_norm(model, codes)
    pooled = codes.mean(axis=(1, 2)).astype(np.float64)
    mean, std = pooled.mean(axis=0), pooled.std(axis=0)
    probe = LogisticRegression(C=10.0, max_iter=2000).fit((pooled - mean) / std, labels)
    init_safe_cnn_from_probe(model, mean, std, probe.coef_, probe.intercept_)
    expected = probe.predict_proba((pooled - mean) / std)
    got = model.predict(inputs, verbose=0)
    np.testing.assert_allclose(got, expected, atol=1e-4)
    assert expected.max(axis=1).mean() > 0.5  # a probe that decides, not a flat 1/3
    with pytest.raises(ValueError, match="does not fit 3 classes"):
        init_safe_cnn_from_probe(model, mean, std, probe.coef_[:2], probe.intercept_[:2])


def test_a_saved_autoencoder_loads_where_only_model_io_is_imported(tmp_path):
    """Its loss (eq. 25) is a registered function: load_model must find it without the caller
    having imported deepfusenet.models.autoencoder (export.py, a notebook, a resumed run)."""
    import subprocess
    import sys

    from deepfusenet.models.model_io import save_model

    path = tmp_path / "autoencoder_visual.keras"
    save_model(compile_autoencoder(build_autoencoder(32, "visual", code_input_size=16)), path)
    code = (
        "from deepfusenet.models.model_io import load_model\n"
        f"model = load_model({str(path)!r})\n"
        "print(model.loss.__name__)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-1500:]
    assert result.stdout.strip().endswith("reconstruction_cost")
