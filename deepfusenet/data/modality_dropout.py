"""Modality dropout: a whole stream of a training sample replaced by "camera down".

With probability ``p`` a sample loses one of its two streams, the visual or the thermal one with
equal chance (each stream is dropped with probability ``p / 2``, never both at once), so the
segmenter learns to work with either camera missing.

"Missing" is the zero tensor in the *normalised* domain, after the model's caffe preprocessing
(RGB -> BGR minus the ImageNet mean): every VGG16 feature of that stream then starts from zeros,
the neutral value the network's weights were trained around. Because the preprocessing is inside
the model, this step writes the raw pixel that the preprocessing maps to zero,
:data:`deepfusenet.models.segmenter.MISSING_STREAM_PIXEL` (the ImageNet mean RGB), over the
whole dropped frame. Inference with a camera down does exactly the same: feed
:func:`missing_stream_frame` (that pixel everywhere) as the absent stream, so the exported graph
needs no extra input and sees what it was trained on.

This is a tf.data step applied after augmentation, never part of an exported model.
"""

from __future__ import annotations

import numpy as np
import tensorflow as tf

from deepfusenet.models.segmenter import MISSING_STREAM_PIXEL


def check_probability(probability: float) -> float:
    """``probability`` as a float in [0, 1], or ValueError naming ``modality_dropout``."""
    value = float(probability)
    if not 0.0 <= value <= 1.0:
        raise ValueError(
            f"modality_dropout={probability}: the probability that a sample loses one stream "
            "must lie in [0, 1] (0 disables it)"
        )
    return value


def missing_stream_frame(height: int, width: int) -> np.ndarray:
    """(H, W, 3) float32 frame of :data:`MISSING_STREAM_PIXEL`: what a stream that is down is fed."""
    return np.broadcast_to(
        np.asarray(MISSING_STREAM_PIXEL, np.float32), (int(height), int(width), 3)
    ).copy()


def drop_modalities(
    visual: tf.Tensor, thermal: tf.Tensor, seed: tf.Tensor, probability: float
) -> tuple[tf.Tensor, tf.Tensor, tf.Tensor]:
    """Replace whole streams of a batch by the missing-stream pixel (module docstring).

    Parameters
    ----------
    visual, thermal : (B, H, W, 3) float32 raw 0-255 pixels
    seed : (2,) int tensor, stateless-random seed
    probability : chance in [0, 1] that a sample loses one stream

    Returns
    -------
    visual, thermal : the batch with the dropped streams replaced
    present : (B, 2) bool, [visual present, thermal present] per sample (never both False)
    """
    probability = check_probability(probability)
    batch = tf.shape(visual)[0]
    draw = tf.random.stateless_uniform([batch], seed, 0.0, 1.0, dtype=tf.float32)
    drop_visual = draw < probability / 2.0
    drop_thermal = (draw >= probability / 2.0) & (draw < probability)
    missing = tf.constant(MISSING_STREAM_PIXEL, tf.float32)

    def replace(images: tf.Tensor, dropped: tf.Tensor) -> tf.Tensor:
        return tf.where(dropped[:, None, None, None], missing, images)

    present = tf.stack([~drop_visual, ~drop_thermal], axis=1)
    return replace(visual, drop_visual), replace(thermal, drop_thermal), present
