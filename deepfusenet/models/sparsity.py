"""The KL-divergence sparsity penalty of a sparse autoencoder (dissertation section 3.3.4).

With ``a_j(x)`` the activation of hidden unit ``j`` (a sigmoid, so in (0, 1)) for input ``x``:

- eq. 24, the average activation of unit ``j`` over the ``m`` inputs of a batch:
  ``rho_hat_j = (1 / m) * sum_i a_j(x_i)``;
- eq. 27, the penalty added to the reconstruction cost (eq. 25), with KL of eq. 26:
  ``beta * sum_j KL(rho || rho_hat_j)`` with
  ``KL(rho || rho_hat) = rho * log(rho / rho_hat) + (1 - rho) * log((1 - rho) / (1 - rho_hat))``.

For a convolutional code map (B, H, W, C) a hidden unit is a channel (its weights are shared over
positions), so ``rho_hat_j`` averages over the batch *and* the positions. ``rho_hat`` is clipped to
[1e-7, 1 - 1e-7] so the logarithms stay finite.
"""

from __future__ import annotations

import keras
from keras import layers, ops

EPSILON = 1e-7


def kl_sparsity_penalty(activations, rho: float, beta: float):
    """``beta * sum_j KL(rho || rho_hat_j)`` (eq. 24, 26-27).

    Parameters
    ----------
    activations : (B, ..., C) tensor of sigmoid activations in [0, 1]; units along the last axis
    rho : sparsity target in (0, 1)
    beta : weight of the penalty (>= 0)

    Returns
    -------
    Scalar tensor (float32).
    """
    values = ops.cast(activations, "float32")
    reduce_axes = tuple(range(len(values.shape) - 1))
    rho_hat = ops.clip(ops.mean(values, axis=reduce_axes), EPSILON, 1.0 - EPSILON)
    kl = rho * ops.log(rho / rho_hat) + (1.0 - rho) * ops.log((1.0 - rho) / (1.0 - rho_hat))
    return beta * ops.sum(kl)


def validate_sparsity(rho: float, beta: float) -> tuple[float, float]:
    """Check ``rho`` in (0, 1) and ``beta`` >= 0 (options --sparsity-target / --sparsity-weight)."""
    if not 0.0 < float(rho) < 1.0:
        raise ValueError(f"sparsity target rho={rho}: expected a value strictly between 0 and 1")
    if float(beta) < 0.0:
        raise ValueError(f"sparsity weight beta={beta}: expected a value >= 0")
    return float(rho), float(beta)


@keras.saving.register_keras_serializable(package="deepfusenet")
class KLSparsity(layers.Layer):
    """Identity layer that adds :func:`kl_sparsity_penalty` of its input to the model's losses.

    Placed after the sigmoid code of an autoencoder during training only; the encoders used for
    inference do not contain it. (A Keras activity regularizer would be divided by the batch size
    in Keras 3, which is not eq. 27.)
    """

    def __init__(self, rho: float = 0.05, beta: float = 3.0, **kwargs):
        super().__init__(**kwargs)
        self.rho, self.beta = validate_sparsity(rho, beta)

    def call(self, inputs):
        self.add_loss(kl_sparsity_penalty(inputs, self.rho, self.beta))
        return inputs

    def compute_output_shape(self, input_shape):
        return input_shape

    def get_config(self):
        return {**super().get_config(), "rho": self.rho, "beta": self.beta}
