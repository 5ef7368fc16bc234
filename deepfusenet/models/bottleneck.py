"""Bottleneck features and the top model trained on them (dissertation A.11).

The conv base of a stream is run ONCE per split over un-augmented images; its output (e.g.
(7, 7, 512) per image for VGG16 at 224 px) is cached on disk (:mod:`deepfusenet.training.feature_cache`)
and a small top model, Flatten -> Dense 256 relu -> Dropout 0.5 -> softmax, is trained on it.

The top model's layers are named ``<stream>_flatten``, ``<stream>_fc1``, ``<stream>_dropout``,
``<stream>_predictions``: the same names as in the fine-tuned stream model, which is initialised
from this one (:func:`copy_head_weights`). A :class:`Head` holds the four layers: built new
(:meth:`Head.new`) or found again in a model, also one loaded from ``.keras`` (:meth:`Head.of`).
"""

from __future__ import annotations

from dataclasses import dataclass

import keras
import numpy as np
from keras import layers

from deepfusenet.models.backbone import caffe_preprocess_layer
from deepfusenet.models.model_io import saved_layer

HEAD_UNITS = 256
HEAD_DROPOUT = 0.5
#: The head's layers, in order; layer ``<stream>_<part>`` (see :func:`head_layer_name`).
HEAD_PARTS = ("flatten", "fc1", "dropout", "predictions")


def head_layer_name(stream: str, part: str) -> str:
    """``<stream>_<part>``, the name of a head layer (``part`` one of :data:`HEAD_PARTS`)."""
    if part not in HEAD_PARTS:
        raise ValueError(f"unknown head part {part!r}; expected one of {HEAD_PARTS}")
    return f"{stream}_{part}"


@dataclass(frozen=True)
class Head:
    """The head of one stream: Flatten -> Dense 256 relu -> Dropout 0.5 -> Dense softmax.

    Attributes
    ----------
    flatten : keras.layers.Flatten, ``<stream>_flatten``
    fc1 : keras.layers.Dense, ``<stream>_fc1``, 256 relu units (the stream embedding)
    dropout : keras.layers.Dropout, ``<stream>_dropout``, rate 0.5
    predictions : keras.layers.Dense, ``<stream>_predictions``, K softmax units in float32

    Examples
    --------
    >>> head = Head.new("visual", n_classes=3)
    >>> head.fc1.name, head.predictions.units
    ('visual_fc1', 3)
    """

    flatten: keras.layers.Layer
    fc1: keras.layers.Layer
    dropout: keras.layers.Layer
    predictions: keras.layers.Layer

    @classmethod
    def new(cls, stream: str, n_classes: int) -> Head:
        """New head layers of ``stream`` for ``n_classes`` classes (not built yet)."""
        return cls(
            layers.Flatten(name=head_layer_name(stream, "flatten")),
            layers.Dense(HEAD_UNITS, activation="relu", name=head_layer_name(stream, "fc1")),
            layers.Dropout(HEAD_DROPOUT, name=head_layer_name(stream, "dropout")),
            # float32 output even under mixed_bfloat16 (softmax and the loss need the range)
            layers.Dense(
                n_classes,
                activation="softmax",
                name=head_layer_name(stream, "predictions"),
                dtype="float32",
            ),
        )

    @classmethod
    def of(cls, model: keras.Model, stream: str) -> Head:
        """The head layers of a model holding them (top model, stream model, trainer), also one
        loaded from ``.keras``, where they are found by name (:func:`saved_layer`)."""
        return cls(*(saved_layer(model, head_layer_name(stream, part)) for part in HEAD_PARTS))

    @property
    def layers(self) -> tuple[keras.layers.Layer, ...]:
        """The four layers in order."""
        return (self.flatten, self.fc1, self.dropout, self.predictions)

    def __call__(self, tensor):
        """Apply the head to ``tensor`` (features) -> softmax probabilities."""
        for layer in self.layers:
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
    output softmax (None, K). ``Head.of(model, stream)`` gives its layers.

    Examples
    --------
    >>> model = build_top_model((7, 7, 512), n_classes=3, stream="visual")
    >>> model.output.shape, Head.of(model, "visual").fc1.units
    ((None, 3), 256)
    """
    inputs = keras.Input(shape=tuple(feature_shape), name=f"{stream}_features")
    outputs = Head.new(stream, n_classes)(inputs)
    return keras.Model(inputs, outputs, name=f"bottleneck_{stream}")


def compile_classifier(model: keras.Model, optimizer: keras.optimizers.Optimizer) -> keras.Model:
    """Compile a softmax classifier: ``optimizer``, sparse categorical cross-entropy, accuracy."""
    model.compile(optimizer=optimizer, loss="sparse_categorical_crossentropy", metrics=["accuracy"])
    return model


def compile_top_model(model: keras.Model, learning_rate: float = 1e-4) -> keras.Model:
    """RMSprop (as A.11) with sparse categorical cross-entropy and accuracy."""
    return compile_classifier(model, keras.optimizers.RMSprop(learning_rate))


def build_feature_extractor(base: keras.Model, stream: str) -> keras.Model:
    """RAW 0-255 (None, S, S, 3) pixels -> caffe preprocessing -> conv base features.

    Parameters
    ----------
    base : keras.Model, a conv base (:func:`deepfusenet.models.backbone.build_conv_base`)
    stream : ``"visual"`` or ``"thermal"``; the input is named after it

    Returns
    -------
    keras.Model ``<stream>_feature_extractor``: (None, S, S, 3) raw -> the base's features.

    Examples
    --------
    >>> from deepfusenet.models.backbone import build_conv_base
    >>> base = build_conv_base("vgg16", "visual", 32, weights="none")
    >>> build_feature_extractor(base, "visual").output.shape
    (None, 1, 1, 512)
    """
    inputs = keras.Input(shape=base.input.shape[1:], name=stream)
    features = base(caffe_preprocess_layer(f"{stream}_caffe_preprocess")(inputs))
    return keras.Model(inputs, features, name=f"{stream}_feature_extractor")


def compute_features(extractor: keras.Model, images: np.ndarray, batch_size: int) -> np.ndarray:
    """Features of ``images`` (N, S, S, 3) raw pixels as float32 (N, *feature_shape)."""
    features = extractor.predict(images, batch_size=batch_size, verbose=0)
    return np.asarray(features, dtype=np.float32)


def copy_head_weights(source: keras.Model, target: keras.Model, stream: str) -> None:
    """Copy ``<stream>_fc1`` and ``<stream>_predictions`` weights from ``source`` to ``target``."""
    source_head, target_head = Head.of(source, stream), Head.of(target, stream)
    target_head.fc1.set_weights(source_head.fc1.get_weights())
    target_head.predictions.set_weights(source_head.predictions.get_weights())
