"""Carry linear logits through a relu ``Dense`` layer into the softmax layer after it.

A head ``fc1`` Dense relu -> [Dropout] -> ``predictions`` Dense softmax can start as a linear
classifier whose logits it knows: per source, 2K ``fc1`` units compute ``relu(z)`` and
``relu(-z)`` of its K logits ``z`` and ``predictions`` adds them with +1 and -1, which is ``z``
exactly for every input. The other ``fc1`` units keep their initialisation with zero weight into
``predictions``: they add nothing at the start and are free to learn.

Why signed and not ``relu(z + offset)`` with one offset cancelling in the softmax (the fusion
head's start until this module): under ``mixed_bfloat16`` ``fc1``'s output is rounded to 8
significant bits, about 0.5 at an offset of 100, and a unit dropped by the Dropout after ``fc1``
moves its class's training logit by ``z + offset`` instead of ``z`` (measured on the CWFID
thermal features, bf16: a training loss under dropout of 0.59 signed, 75 with the offset 100,
and a start of test accuracy 0.762 instead of the probe's 0.834); a logit below ``-offset`` was
clipped too.
"""

from __future__ import annotations

from collections.abc import Sequence

import keras
import numpy as np


def carry_logits(
    fc1: keras.layers.Layer,
    predictions: keras.layers.Layer,
    sources: Sequence[tuple[slice, np.ndarray, np.ndarray]],
) -> None:
    """Set ``fc1`` and ``predictions`` so that the softmax is that of the summed source logits.

    Source ``i`` (rows ``rows`` of ``fc1``'s input, a linear map ``kernel``, ``bias``; its logits
    ``z_i = x[rows] @ kernel + bias``) gets the ``fc1`` units ``2Ki .. 2K(i+1) - 1``:
    ``relu(z_i)`` then ``relu(-z_i)``. The ``predictions`` kernel adds them per class (identity
    blocks, ``-identity`` for ``relu(-z)``) and its bias is 0, so the output is
    ``softmax(sum_i z_i)`` exactly.

    Parameters
    ----------
    fc1 : built Dense (relu) with kernel (D, U), U >= 2K * len(sources)
    predictions : built Dense (softmax) with kernel (U, K)
    sources : ``(rows, kernel (len(rows), K), bias (K,))`` per carried classifier

    Raises
    ------
    ValueError
        ``fc1`` too narrow, or a source's kernel not (rows, K).
    """
    kernel, bias = (np.array(w) for w in fc1.get_weights())
    out_kernel, out_bias = (np.array(w) for w in predictions.get_weights())
    n_classes = out_kernel.shape[1]
    width = 2 * n_classes
    if kernel.shape[1] < width * len(sources):
        raise ValueError(
            f"carry_logits: {fc1.name} has {kernel.shape[1]} units, {len(sources)} sources of "
            f"{n_classes} logits need {width * len(sources)}"
        )
    out_kernel[:] = 0.0
    out_bias[:] = 0.0
    for index, (rows, source_kernel, source_bias) in enumerate(sources):
        source_kernel = np.asarray(source_kernel)
        expected = (len(range(*rows.indices(kernel.shape[0]))), n_classes)
        if source_kernel.shape != expected:
            raise ValueError(
                f"carry_logits: source {index} has a kernel of shape {source_kernel.shape}; "
                f"expected {expected} (its rows of {fc1.name}'s input, K classes)"
            )
        for part, sign in enumerate((1.0, -1.0)):
            start = index * width + part * n_classes
            units = slice(start, start + n_classes)
            kernel[:, units] = 0.0
            kernel[rows, units] = sign * source_kernel
            bias[units] = sign * np.asarray(source_bias)
            out_kernel[units, :] = sign * np.eye(n_classes)
    fc1.set_weights([kernel, bias])
    predictions.set_weights([out_kernel, out_bias])
