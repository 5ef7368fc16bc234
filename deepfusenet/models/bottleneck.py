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

from deepfusenet.models.backbone import input_preprocess_layer
from deepfusenet.models.frozen_norm import set_standardisation
from deepfusenet.models.model_io import saved_layer

HEAD_UNITS = 256
HEAD_DROPOUT = 0.5
#: The head's layers, in order; layer ``<stream>_<part>`` (see :func:`head_layer_name`).
HEAD_PARTS = ("flatten", "fc1", "dropout", "predictions")
#: ``--head``: ``flatten`` (A.11: Flatten, layer ``<stream>_flatten``) or ``gap`` (global average
#: pooling, layer ``<stream>_gap``: 512 inputs to fc1 instead of 7 x 7 x 512 on few pairs)
HEAD_POOLINGS = ("flatten", "gap")


def head_layer_name(stream: str, part: str) -> str:
    """``<stream>_<part>``, the name of a head layer (``part`` one of :data:`HEAD_PARTS` or
    ``gap``, the pooling of a ``gap`` head in place of ``flatten``)."""
    if part not in (*HEAD_PARTS, "gap", "feature_norm"):
        raise ValueError(f"unknown head part {part!r}; expected one of {HEAD_PARTS}")
    return f"{stream}_{part}"


@dataclass(frozen=True)
class Head:
    """The head of one stream: [feature norm ->] Flatten -> Dense 256 relu -> Dropout 0.5 ->
    Dense softmax.

    Attributes
    ----------
    flatten : keras.layers.Flatten, ``<stream>_flatten`` (or GlobalAveragePooling2D ``<stream>_gap``)
    fc1 : keras.layers.Dense, ``<stream>_fc1``, 256 relu units (the stream embedding)
    dropout : keras.layers.Dropout, ``<stream>_dropout``, rate 0.5
    predictions : keras.layers.Dense, ``<stream>_predictions``, K softmax units in float32
    norm : ``None``, or a frozen BatchNormalization ``<stream>_feature_norm`` in front of the
        pooling that standardises each feature channel with the training features' mean and
        variance (:func:`set_feature_norm`). Conv-base features can be large (the HED VGG16's
        reach the hundreds), which makes the head's first logits huge, its loss ~20 and every
        later update large; standardised, the head starts near chance and fine-tuning, where the
        statistics stay frozen, starts from the head's own input distribution.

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
    norm: keras.layers.Layer | None = None

    @classmethod
    def new(
        cls, stream: str, n_classes: int, pooling: str = "flatten", feature_norm: bool = False
    ) -> Head:
        """New head layers of ``stream`` for ``n_classes`` classes (not built yet).

        ``pooling`` (one of :data:`HEAD_POOLINGS`) makes the first layer a ``Flatten``
        (``<stream>_flatten``) or a ``GlobalAveragePooling2D`` (``<stream>_gap``);
        ``feature_norm`` adds the frozen ``<stream>_feature_norm`` in front of it.
        """
        if pooling not in HEAD_POOLINGS:
            raise ValueError(f"--head {pooling!r}: expected one of {HEAD_POOLINGS}")
        pool = (
            layers.Flatten(name=head_layer_name(stream, "flatten"))
            if pooling == "flatten"
            else layers.GlobalAveragePooling2D(name=head_layer_name(stream, "gap"))
        )
        return cls(
            pool,
            layers.Dense(HEAD_UNITS, activation="relu", name=head_layer_name(stream, "fc1")),
            layers.Dropout(HEAD_DROPOUT, name=head_layer_name(stream, "dropout")),
            # float32 output even under mixed_bfloat16 (softmax and the loss need the range)
            layers.Dense(
                n_classes,
                activation="softmax",
                name=head_layer_name(stream, "predictions"),
                dtype="float32",
            ),
            layers.BatchNormalization(name=head_layer_name(stream, "feature_norm"), trainable=False)
            if feature_norm
            else None,
        )

    @classmethod
    def of(cls, model: keras.Model, stream: str) -> Head:
        """The head layers of a model holding them (top model, stream model, trainer), also one
        loaded from ``.keras``, where they are found by name (:func:`saved_layer`); the pooling
        is ``<stream>_flatten`` or ``<stream>_gap``."""
        names = {layer.name for layer in model.layers}
        pool = "gap" if head_layer_name(stream, "gap") in names else "flatten"
        parts = (pool, *HEAD_PARTS[1:])
        norm = head_layer_name(stream, "feature_norm")
        return cls(
            *(saved_layer(model, head_layer_name(stream, part)) for part in parts),
            norm=saved_layer(model, norm) if norm in names else None,
        )

    @property
    def pooling(self) -> str:
        """``flatten`` or ``gap``."""
        return "gap" if isinstance(self.flatten, layers.GlobalAveragePooling2D) else "flatten"

    @property
    def layers(self) -> tuple[keras.layers.Layer, ...]:
        """The layers in order (the norm first, when there is one)."""
        head = (self.flatten, self.fc1, self.dropout, self.predictions)
        return head if self.norm is None else (self.norm, *head)

    def embed(self, tensor):
        """Features -> the ``<stream>_fc1`` activations (the stream embedding)."""
        if self.norm is not None:
            tensor = self.norm(tensor)
        return self.fc1(self.flatten(tensor))

    def __call__(self, tensor):
        """Apply the head to ``tensor`` (features) -> softmax probabilities."""
        for layer in self.layers:
            tensor = layer(tensor)
        return tensor


def set_feature_norm(model: keras.Model, stream: str, features: np.ndarray) -> None:
    """Set ``<stream>_feature_norm`` of ``model`` to the per-channel statistics of ``features``.

    Parameters
    ----------
    model : a model holding the head of ``stream`` with a norm (``Head.new(..., feature_norm=True)``)
    features : (N, ..., C) training features of the conv base; mean and variance per channel C
    """
    norm = Head.of(model, stream).norm
    if norm is None:
        raise ValueError(f"model {model.name!r} has no {stream}_feature_norm layer")
    set_standardisation(norm, features)


def build_top_model(
    feature_shape: tuple[int, ...],
    n_classes: int,
    stream: str,
    pooling: str = "flatten",
    feature_norm: bool = False,
) -> keras.Model:
    """The A.11 top model on cached features.

    Parameters
    ----------
    feature_shape : shape of one feature map, e.g. (7, 7, 512)
    n_classes : number of classes K
    stream : ``"visual"`` or ``"thermal"`` (prefix of the layer names)
    pooling : ``flatten`` (A.11) or ``gap`` (:data:`HEAD_POOLINGS`)
    feature_norm : a frozen per-channel standardisation in front (:class:`Head`; set it with
        :func:`set_feature_norm`)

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
    outputs = Head.new(stream, n_classes, pooling, feature_norm)(inputs)
    return keras.Model(inputs, outputs, name=f"bottleneck_{stream}")


def compile_classifier(
    model: keras.Model, optimizer: keras.optimizers.Optimizer, label_smoothing: float = 0.0
) -> keras.Model:
    """Compile a softmax classifier: ``optimizer``, cross-entropy, accuracy.

    ``label_smoothing`` 0: sparse categorical cross-entropy on integer labels; > 0: categorical
    cross-entropy with that smoothing, on one-hot labels (:func:`classifier_targets`).
    """
    loss = (
        keras.losses.CategoricalCrossentropy(label_smoothing=float(label_smoothing))
        if label_smoothing > 0
        else "sparse_categorical_crossentropy"
    )
    model.compile(optimizer=optimizer, loss=loss, metrics=["accuracy"])
    return model


def classifier_targets(labels: np.ndarray, n_classes: int, label_smoothing: float) -> np.ndarray:
    """The targets :func:`compile_classifier` expects: ``labels`` (N,) int, or one-hot (N, K)
    float32 when ``label_smoothing`` > 0.

    Examples
    --------
    >>> classifier_targets(np.array([1, 0]), 3, 0.1)
    array([[0., 1., 0.],
           [1., 0., 0.]], dtype=float32)
    """
    if label_smoothing > 0:
        return np.eye(n_classes, dtype=np.float32)[np.asarray(labels, dtype=np.int64)]
    return labels


def compile_top_model(model: keras.Model, learning_rate: float = 1e-4) -> keras.Model:
    """RMSprop with sparse categorical cross-entropy and accuracy (the ``legacy`` recipe; A.11
    imports RMSprop but compiles with SGD, see :mod:`deepfusenet.training.recipe`)."""
    return compile_classifier(model, keras.optimizers.RMSprop(learning_rate))


def build_feature_extractor(base: keras.Model, stream: str, scaling: str = "caffe") -> keras.Model:
    """RAW 0-255 (None, S, S, 3) pixels -> input scaling -> conv base features.

    Parameters
    ----------
    base : keras.Model, a conv base (:func:`deepfusenet.models.backbone.build_conv_base`)
    stream : ``"visual"`` or ``"thermal"``; the input is named after it
    scaling : ``caffe`` or ``unit`` (:func:`deepfusenet.models.backbone.input_preprocess_layer`)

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
    features = base(input_preprocess_layer(stream, scaling)(inputs))
    return keras.Model(inputs, features, name=f"{stream}_feature_extractor")


def compute_features(extractor: keras.Model, images: np.ndarray, batch_size: int) -> np.ndarray:
    """Features of ``images`` (N, S, S, 3) raw pixels as float32 (N, *feature_shape)."""
    features = extractor.predict(images, batch_size=batch_size, verbose=0)
    return np.asarray(features, dtype=np.float32)


def copy_head_weights(source: keras.Model, target: keras.Model, stream: str) -> None:
    """Copy ``<stream>_fc1``, ``<stream>_predictions`` (and ``<stream>_feature_norm``) weights
    from ``source`` to ``target``."""
    source_head, target_head = Head.of(source, stream), Head.of(target, stream)
    target_head.fc1.set_weights(source_head.fc1.get_weights())
    target_head.predictions.set_weights(source_head.predictions.get_weights())
    if (source_head.norm is None) != (target_head.norm is None):
        raise ValueError(
            f"the heads of {source.name!r} and {target.name!r} differ: one has "
            f"{stream}_feature_norm, the other not (trained with another recipe?)"
        )
    if source_head.norm is not None:
        target_head.norm.set_weights(source_head.norm.get_weights())
