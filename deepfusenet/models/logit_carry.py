"""Carry linear logits through a relu ``Dense`` layer into the softmax layer after it.

A head ``fc1`` Dense relu -> [Dropout] -> ``predictions`` Dense softmax can start as a linear
classifier whose logits it knows: some ``fc1`` units compute the logits so that the relu passes
them, and ``predictions`` adds those units per class. The other ``fc1`` units keep their
initialisation with zero weight into ``predictions``: they add nothing at the start and are free
to learn. Two ways through the relu (:func:`carry_logits`):

- ``offset``: K units per source compute ``z + offset``, positive while ``z > -offset``; the
  offset is the same for every class, so it cancels in the softmax. The fusion head's
  (:func:`deepfusenet.models.fusion.init_fusion_from_streams`, :data:`LOGIT_OFFSET`).
- signed (``offset=None``): 2K units per source compute ``relu(z)`` and ``relu(-z)``, added with
  +1 and -1: exact for every input. With a Dropout after ``fc1`` a dropped unit moves its
  class's training logit by ``z`` here, by ``z + offset`` with an offset, and under
  ``mixed_bfloat16`` ``fc1``'s output is rounded to 8 significant bits, about 0.5 at 100: the
  bottleneck head started as the linear probe (:mod:`deepfusenet.models.probe_head`) uses it.
"""

from __future__ import annotations

from collections.abc import Sequence

import keras
import numpy as np

#: offset that keeps carried logits positive through ``fc1``'s relu (the fusion head's)
LOGIT_OFFSET = 100.0


def carry_logits(
    fc1: keras.layers.Layer,
    predictions: keras.layers.Layer,
    sources: Sequence[tuple[slice, np.ndarray, np.ndarray]],
    offset: float | None = LOGIT_OFFSET,
) -> None:
    """Set ``fc1`` and ``predictions`` so that the softmax is that of the summed source logits.

    Source ``i`` (rows ``rows`` of ``fc1``'s input, a linear map ``kernel``, ``bias``; its logits
    ``z_i = x[rows] @ kernel + bias``) gets ``fc1`` units from ``i*K`` (``i*2K`` signed):
    ``relu(z_i + offset)``, or ``relu(z_i)`` then ``relu(-z_i)``. The ``predictions`` kernel adds
    them per class (identity blocks, ``-identity`` for ``relu(-z)``) and its bias is 0, so the
    output is ``softmax(sum_i z_i)``: exactly when signed, wherever every ``z_i > -offset``
    otherwise.

    Parameters
    ----------
    fc1 : built Dense (relu) with kernel (D, U), U >= K * len(sources) (2K signed)
    predictions : built Dense (softmax) with kernel (U, K)
    sources : ``(rows, kernel (len(rows), K), bias (K,))`` per carried classifier
    offset : added to every carried logit before the relu (positive), or ``None``: signed

    Raises
    ------
    ValueError
        ``fc1`` too narrow, a source's kernel not (rows, K), or a non-positive offset.
    """
    kernel, bias = (np.array(w) for w in fc1.get_weights())
    out_kernel, out_bias = (np.array(w) for w in predictions.get_weights())
    n_classes = out_kernel.shape[1]
    signs = (1.0, -1.0) if offset is None else (1.0,)
    width = n_classes * len(signs)
    if kernel.shape[1] < width * len(sources) or (offset is not None and not offset > 0):
        raise ValueError(
            f"carry_logits: {fc1.name} has {kernel.shape[1]} units, {len(sources)} sources of "
            f"{n_classes} logits need {width * len(sources)}; offset {offset} must be > 0 or None"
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
        for part, sign in enumerate(signs):
            start = index * width + part * n_classes
            units = slice(start, start + n_classes)
            kernel[:, units] = 0.0
            kernel[rows, units] = sign * source_kernel
            bias[units] = sign * np.asarray(source_bias) + (offset or 0.0)
            out_kernel[units, :] = sign * np.eye(n_classes)
    fc1.set_weights([kernel, bias])
    predictions.set_weights([out_kernel, out_bias])
