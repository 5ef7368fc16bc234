"""Bottleneck features and the top model trained on them (dissertation A.11).

The conv base of a stream is run ONCE per split over un-augmented images; its output (e.g.
(7, 7, 512) per image for VGG16 at 224 px) is cached on disk (:mod:`deepfusenet.training.feature_cache`)
and a small top model, Flatten -> Dense 256 relu -> Dropout 0.5 -> softmax, is trained on it.

The top model's layers are named ``<stream>_flatten``, ``<stream>_fc1``, ``<stream>_dropout``,
``<stream>_predictions``: the same names as in the fine-tuned stream model, which is initialised
from this one by name (:func:`copy_head_weights`).
"""

from __future__ import annotations

import keras
import numpy as np
from keras import layers

from deepfusenet.models.backbone import caffe_preprocess_layer

HEAD_UNITS = 256
HEAD_DROPOUT = 0.5


def head_layers(stream: str, n_classes: int) -> list[keras.layers.Layer]:
    """New head layers of ``stream``: Flatten, Dense 256 relu, Dropout 0.5, Dense softmax."""
    return [
        layers.Flatten(name=f"{stream}_flatten"),
        layers.Dense(HEAD_UNITS, activation="relu", name=f"{stream}_fc1"),
        layers.Dropout(HEAD_DROPOUT, name=f"{stream}_dropout"),
        # float32 output even under mixed_bfloat16 (softmax and the loss need the range)
        layers.Dense(
            n_classes, activation="softmax", name=f"{stream}_predictions", dtype="float32"
        ),
    ]


def apply_layers(tensor, stack):
    """Call each layer of ``stack`` in turn on ``tensor``."""
    for layer in stack:
        tensor = layer(tensor)
    return tensor


def build_top_model(feature_shape: tuple[int, ...], n_classes: int, stream: str) -> keras.Model:
    """The A.11 top model on cached features.

    Parameters
    ----------
    feature_shape : shape of one feature map, e.g. (7, 7, 512)
    n_classes : number of classes K
    stream : ``"visual"`` or ``"thermal"`` (prefix of the layer names)

    Returns
    -------
    keras.Model ``bottleneck_<stream>``: input ``<stream>_features`` (None, *feature_shape),
    output softmax (None, K).
    """
    inputs = keras.Input(shape=tuple(feature_shape), name=f"{stream}_features")
    outputs = apply_layers(inputs, head_layers(stream, n_classes))
    return keras.Model(inputs, outputs, name=f"bottleneck_{stream}")


def compile_classifier(model: keras.Model, optimizer: keras.optimizers.Optimizer) -> keras.Model:
    """Compile a softmax classifier: ``optimizer``, sparse categorical cross-entropy, accuracy."""
    model.compile(optimizer=optimizer, loss="sparse_categorical_crossentropy", metrics=["accuracy"])
    return model


def compile_top_model(model: keras.Model, learning_rate: float = 1e-4) -> keras.Model:
    """RMSprop (as A.11) with sparse categorical cross-entropy and accuracy."""
    return compile_classifier(model, keras.optimizers.RMSprop(learning_rate))


def build_feature_extractor(base: keras.Model, stream: str) -> keras.Model:
    """RAW 0-255 (None, S, S, 3) pixels -> caffe preprocessing -> conv base features."""
    inputs = keras.Input(shape=base.input.shape[1:], name=stream)
    features = base(caffe_preprocess_layer(f"{stream}_caffe_preprocess")(inputs))
    return keras.Model(inputs, features, name=f"{stream}_feature_extractor")


def compute_features(extractor: keras.Model, images: np.ndarray, batch_size: int) -> np.ndarray:
    """Features of ``images`` (N, S, S, 3) raw pixels as float32 (N, *feature_shape)."""
    features = extractor.predict(images, batch_size=batch_size, verbose=0)
    return np.asarray(features, dtype=np.float32)


def copy_head_weights(source: keras.Model, target: keras.Model, stream: str) -> None:
    """Copy ``<stream>_fc1`` and ``<stream>_predictions`` weights from ``source`` to ``target``."""
    for name in (f"{stream}_fc1", f"{stream}_predictions"):
        target.get_layer(name).set_weights(source.get_layer(name).get_weights())
