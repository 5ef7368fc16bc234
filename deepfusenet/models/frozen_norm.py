"""A frozen BatchNormalization used as a fixed per-channel standardisation.

Heads on conv features or sparse codes standardise their input with the *training* data's
statistics and keep them fixed: ``y = (x - mean_c) / sqrt(var_c + epsilon)`` per channel ``c``.
"""

from __future__ import annotations

import keras
import numpy as np


def set_standardisation(norm: keras.layers.BatchNormalization, values: np.ndarray) -> None:
    """Set ``norm`` to standardise with the per-channel mean and variance of ``values``.

    Parameters
    ----------
    norm : a BatchNormalization layer (frozen: ``trainable=False``) over the last axis
    values : (N, ..., C) training inputs of the layer; statistics over every axis but the last

    Examples
    --------
    >>> norm = keras.layers.BatchNormalization(trainable=False)
    >>> norm.build((None, 2))
    >>> set_standardisation(norm, np.array([[0.0, 10.0], [2.0, 30.0]]))
    >>> [float(v) for v in norm.moving_mean.numpy()], [float(v) for v in norm.moving_variance.numpy()]
    ([1.0, 20.0], [1.0, 100.0])
    """
    flat = np.asarray(values, dtype=np.float64).reshape(-1, values.shape[-1])
    channels = values.shape[-1]
    norm.set_weights(
        [np.ones(channels, np.float32), np.zeros(channels, np.float32),
         flat.mean(axis=0).astype(np.float32), flat.var(axis=0).astype(np.float32)]
    )  # fmt: skip
