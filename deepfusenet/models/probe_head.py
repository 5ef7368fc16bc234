"""A bottleneck head that starts as the linear probe of its features (linear probing, then
fine-tuning: LP-FT).

The probe (:mod:`deepfusenet.training.linear_probe`) is a logistic regression on the globally
average-pooled features ``g`` (per channel ``c``), standardised with the training split's mean
``m_c`` and standard deviation ``t_c`` of ``g``: ``z = W ((g - m) / t) + b``. The head's input to
``fc1`` is ``h = pool(norm(f))``: ``norm`` (when present) is the frozen BatchNormalization
``gamma (f - mu) / sqrt(var + eps) + beta`` with per-pixel statistics (``s_c = sqrt(var_c + eps)``,
not the pooled ``t_c``), ``pool`` a global average (or a Flatten). Both are per-channel affine,
so ``g_c = (h_c - beta_c) s_c / gamma_c + mu_c`` and the probe is, exactly, a linear map of
``h``: kernel ``W_kc s_c / (gamma_c t_c)`` (divided by the H * W positions for a Flatten head)
and a bias that absorbs the shifts. :func:`init_head_from_probe` writes that map into the head
through ``fc1``'s relu with :func:`deepfusenet.models.logit_carry.carry_logits`; the head's
softmax is then the probe's ``predict_proba``, and the other 256 - 2K ``fc1`` units keep their
random initialisation with zero weight into ``predictions``.

References
----------
A. Kumar, A. Raghunathan, R. Jones, T. Ma, P. Liang, "Fine-Tuning can Distort Pretrained
Features and Underperform Out-of-Distribution", ICLR 2022, arXiv:2202.10054 (LP-FT).
"""

from __future__ import annotations

import keras
import numpy as np

from deepfusenet.models.bottleneck import Head
from deepfusenet.models.logit_carry import carry_logits


def probe_through_norm(
    norm: keras.layers.Layer | None,
    mean: np.ndarray,
    std: np.ndarray,
    coef: np.ndarray,
    intercept: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The probe as a linear map of ``pool(norm(f))``, the pooled output of a frozen norm.

    Parameters
    ----------
    norm : the frozen BatchNormalization in front of the pooling (per-pixel statistics), or
        ``None`` (the pooled features themselves)
    mean, std : (C,) the probe's standardiser of the pooled features
    coef, intercept : (K, C) and (K,) the probe's logits on the standardised pooled features

    Returns
    -------
    kernel : (C, K) float64
    bias : (K,) float64; ``pool(norm(f)) @ kernel + bias`` = the probe's logits
    """
    channels = len(mean)
    scale, shift, centre = np.ones(channels), np.zeros(channels), np.zeros(channels)
    if norm is not None:
        gamma, beta, moving_mean, moving_variance = (
            np.asarray(w, float) for w in norm.get_weights()
        )
        scale = gamma / np.sqrt(moving_variance + norm.epsilon)
        shift, centre = beta, moving_mean
    weights = coef / std  # (K, C): logits per unit of pooled feature
    kernel = (weights / scale).T  # (C, K)
    bias = intercept + weights @ (centre - mean - shift / scale)
    return kernel, bias


def check_probe_shapes(
    mean: np.ndarray, std: np.ndarray, coef: np.ndarray, intercept: np.ndarray, n_classes: int
) -> tuple[np.ndarray, ...]:
    """``mean, std, coef, intercept`` as float arrays of shapes (C,), (C,), (K, C), (K,).

    Raises
    ------
    ValueError
        Shapes that do not fit each other or ``n_classes`` (the message gives them).
    """
    mean, std = np.asarray(mean, float), np.asarray(std, float)
    coef, intercept = np.asarray(coef, float), np.asarray(intercept, float)
    channels = len(mean)
    if (
        std.shape != (channels,)
        or coef.shape != (n_classes, channels)
        or intercept.shape != (n_classes,)
    ):
        raise ValueError(
            f"probe of mean {mean.shape}, std {std.shape}, coef {coef.shape}, intercept "
            f"{intercept.shape} does not fit {n_classes} classes; expected (C,), (C,), (K, C), "
            "(K,)"
        )
    return mean, std, coef, intercept


def probe_as_head_map(
    head: Head, mean: np.ndarray, std: np.ndarray, coef: np.ndarray, intercept: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The probe as a linear map of the head's ``fc1`` input, logits centred over the classes.

    Parameters
    ----------
    head : a built :class:`~deepfusenet.models.bottleneck.Head` (``gap`` or ``flatten``, with or
        without its ``feature_norm``)
    mean, std : (C,) the probe's standardiser of the pooled features
    coef, intercept : (K, C) and (K,) the probe's logits on the standardised pooled features

    Returns
    -------
    kernel : (D, K) float64, D = ``fc1``'s input width (C, or H * W * C for a Flatten head)
    bias : (K,) float64; ``fc1_input @ kernel + bias`` = the probe's logits minus their mean
        over the classes (the same softmax)

    Raises
    ------
    ValueError
        Shapes that do not fit each other or the head.
    """
    inputs, n_classes = head.fc1.kernel.shape[0], head.predictions.kernel.shape[1]
    mean, std, coef, intercept = check_probe_shapes(mean, std, coef, intercept, n_classes)
    channels = len(mean)
    if inputs % channels:
        raise ValueError(
            f"a probe of {channels} features does not fit the head {head.fc1.name} ({inputs} "
            f"inputs): expected C dividing {inputs}"
        )
    kernel, bias = probe_through_norm(head.norm, mean, std, coef, intercept)
    positions = inputs // channels
    if head.pooling == "flatten":  # Flatten order (H, W, C): channel fastest
        kernel = np.tile(kernel / positions, (positions, 1))
    elif positions != 1:
        raise ValueError(f"{head.fc1.name}: a gap head has {inputs} inputs, the probe {channels}")
    return kernel - kernel.mean(axis=1, keepdims=True), bias - bias.mean()


def init_head_from_probe(
    model: keras.Model,
    stream: str,
    mean: np.ndarray,
    std: np.ndarray,
    coef: np.ndarray,
    intercept: np.ndarray,
) -> None:
    """Start the head of ``stream`` in ``model`` as the linear probe (see module docstring).

    The probe's K logits go through ``fc1``'s relu signed (``relu(z)`` and ``relu(-z)``, 2K units,
    :func:`~deepfusenet.models.logit_carry.carry_logits`): exact for every
    input, and a unit dropped by the head's Dropout moves its logit by ``z``, not by an offset
    (measured on the CWFID thermal features, bf16: a training loss under dropout of 0.59 against
    7.9 with an offset twice the most negative logit and 75 with the fusion head's offset 100).

    Parameters
    ----------
    model : a model holding the built head (:func:`~deepfusenet.models.bottleneck.build_top_model`),
        its ``feature_norm`` already set
    stream : ``"visual"`` or ``"thermal"``
    mean, std, coef, intercept : the fitted probe (:func:`probe_as_head_map`)
    """
    head = Head.of(model, stream)
    kernel, bias = probe_as_head_map(head, mean, std, coef, intercept)
    carry_logits(head.fc1, head.predictions, [(slice(0, len(kernel)), kernel, bias)])
