"""The KL sparsity penalty of eq. 26-27 on activations whose answer is known."""

from __future__ import annotations

import math

import keras
import numpy as np
import pytest

from deepfusenet.models.sparsity import KLSparsity, kl_sparsity_penalty


def kl(rho, rho_hat):
    return rho * math.log(rho / rho_hat) + (1 - rho) * math.log((1 - rho) / (1 - rho_hat))


def test_penalty_of_constant_activation():
    activations = np.full((4, 3), 0.5, dtype=np.float32)  # 3 hidden units, rho_hat = 0.5 each
    value = float(kl_sparsity_penalty(activations, rho=0.1, beta=2.0))
    assert value == pytest.approx(2.0 * 3 * kl(0.1, 0.5), rel=1e-5)


def test_penalty_averages_over_batch_and_positions_per_channel():
    # channel 0 mean 0.2, channel 1 mean 0.05 (= rho: no penalty)
    activations = np.zeros((2, 2, 2, 2), dtype=np.float32)
    activations[..., 0] = [[[0.1, 0.3], [0.2, 0.2]], [[0.4, 0.0], [0.2, 0.2]]]
    activations[..., 1] = 0.05
    value = float(kl_sparsity_penalty(activations, rho=0.05, beta=1.0))
    assert value == pytest.approx(kl(0.05, 0.2), rel=1e-5)


def test_penalty_is_zero_at_the_target_and_finite_at_saturation():
    assert float(kl_sparsity_penalty(np.full((3, 5), 0.3), rho=0.3, beta=5.0)) == pytest.approx(
        0.0, abs=1e-6
    )
    assert math.isfinite(float(kl_sparsity_penalty(np.ones((2, 4)), rho=0.05, beta=1.0)))


def test_layer_adds_the_penalty_and_passes_input_through():
    inputs = keras.Input((3,))
    layer = KLSparsity(rho=0.1, beta=2.0)
    model = keras.Model(inputs, layer(inputs))
    x = np.full((4, 3), 0.5, dtype=np.float32)
    np.testing.assert_array_equal(np.asarray(model(x)), x)
    assert float(model.losses[0]) == pytest.approx(2.0 * 3 * kl(0.1, 0.5), rel=1e-5)
    assert KLSparsity.from_config(layer.get_config()).rho == 0.1


@pytest.mark.parametrize(("rho", "beta"), [(0.0, 1.0), (1.0, 1.0), (0.1, -1.0)])
def test_bad_options_refused(rho, beta):
    with pytest.raises(ValueError, match="sparsity"):
        KLSparsity(rho=rho, beta=beta)
