"""Fine-tuning one stream (dissertation A.13), with the frozen prefix run only once.

The stream model (saved as ``finetune_<stream>.keras``)::

    <stream> (None, S, S, 3) raw 0-255 -> <stream>_caffe_preprocess -> <stream>_<backbone>
        (lower layers frozen, last conv block trainable) -> <stream>_flatten -> <stream>_fc1
        (Dense 256 relu) -> <stream>_dropout -> <stream>_predictions (softmax)

Its head starts from the bottleneck stage's top model. The optimiser and schedule come from the
run's recipe (:mod:`deepfusenet.training.recipe`); :func:`compile_trainer` and
:func:`learning_rate_schedule` are the ``legacy`` recipe's (SGD, momentum 0.5, learning rate 5e-4
for the first half of the epochs, then 5e-5). The input scaling (caffe or /255) and the head's
pooling (flatten or gap) are the recipe's too.

Speed: the frozen layers never change, so their output (the *freeze-boundary features*, e.g.
(14, 14, 512) for VGG16 at 224 px) is computed once for a fixed number of augmented copies of the
training split (augmentation from the paired pipeline, identical geometry for both streams) and
cached. Training then runs only the last block + head (the *trainer* model, which shares its
layers with the stream model) on those cached features. The cost: augmentation is limited to the
cached copies instead of a fresh draw every epoch.
"""

from __future__ import annotations

import math

import keras

from deepfusenet.models.backbone import input_preprocess_layer
from deepfusenet.models.bottleneck import Head, compile_classifier
from deepfusenet.models.model_io import saved_layer

LEARNING_RATE = 5e-4
LOWER_LEARNING_RATE = 5e-5
MOMENTUM = 0.5


def build_stream_model(
    base: keras.Model,
    stream: str,
    n_classes: int,
    pooling: str = "flatten",
    scaling: str = "caffe",
    feature_norm: bool = False,
) -> keras.Model:
    """``finetune_<stream>``: raw pixels -> preprocessing -> ``base`` -> a new head (see module).

    Parameters
    ----------
    base : keras.Model, the stream's conv base (:func:`~deepfusenet.models.backbone.build_conv_base`)
    stream : ``"visual"`` or ``"thermal"``; the input is named after it
    n_classes : number of classes K
    pooling : the head's ``flatten`` or ``gap`` (:data:`~deepfusenet.models.bottleneck.HEAD_POOLINGS`)
    scaling : ``caffe`` or ``unit`` (:func:`~deepfusenet.models.backbone.input_preprocess_layer`)
    feature_norm : the head's frozen feature standardisation (:class:`~deepfusenet.models.bottleneck.Head`)

    Returns
    -------
    keras.Model: (None, S, S, 3) raw 0-255 -> softmax (None, K). ``Head.of(model, stream)``
    gives its head, :func:`conv_base_of` its base.

    Examples
    --------
    >>> from deepfusenet.models.backbone import build_conv_base
    >>> base = build_conv_base("vgg16", "visual", 32, weights="none")
    >>> model = build_stream_model(base, "visual", n_classes=3)
    >>> model.name, model.output.shape, conv_base_of(model) is base
    ('finetune_visual', (None, 3), True)
    """
    inputs = keras.Input(shape=base.input.shape[1:], name=stream)
    x = base(input_preprocess_layer(stream, scaling)(inputs))
    outputs = Head.new(stream, n_classes, pooling, feature_norm)(x)
    return keras.Model(inputs, outputs, name=f"finetune_{stream}")


def conv_base_of(model: keras.Model) -> keras.Model:
    """The conv base nested in a stream model or a trainer (its one sub-model), also after a
    reload from ``.keras``.

    Raises
    ------
    ValueError
        ``model`` does not hold exactly one nested model.
    """
    nested = [layer for layer in model.layers if isinstance(layer, keras.Model)]
    if len(nested) != 1:
        raise ValueError(
            f"model {model.name!r} holds {len(nested)} nested models; expected a stream model "
            "or trainer with one conv base"
        )
    return nested[0]


def build_trainer(last_block: keras.Model, stream_model: keras.Model, stream: str) -> keras.Model:
    """Freeze-boundary features -> last block -> head; layers shared with ``stream_model``.

    Returns
    -------
    keras.Model ``finetune_<stream>_trainer`` with input ``<stream>_boundary_features``.

    Examples
    --------
    >>> from deepfusenet.models.backbone import build_conv_base, split_at_freeze_boundary
    >>> base = build_conv_base("vgg16", "visual", 32, weights="none")
    >>> _, last_block = split_at_freeze_boundary(base, "vgg16")
    >>> trainer = build_trainer(last_block, build_stream_model(base, "visual", 3), "visual")
    >>> trainer.input.shape, trainer.output.shape
    ((None, 2, 2, 512), (None, 3))
    """
    inputs = keras.Input(shape=last_block.input.shape[1:], name=f"{stream}_boundary_features")
    outputs = Head.of(stream_model, stream)(last_block(inputs))
    return keras.Model(inputs, outputs, name=f"finetune_{stream}_trainer")


def compile_trainer(model: keras.Model, learning_rate: float = LEARNING_RATE) -> keras.Model:
    """SGD(learning_rate, momentum 0.5), sparse categorical cross-entropy, accuracy."""
    return compile_classifier(model, keras.optimizers.SGD(learning_rate, momentum=MOMENTUM))


def learning_rate_schedule(epochs: int):
    """Epoch -> learning rate: 5e-4 for the first ceil(epochs / 2) epochs, then 5e-5."""
    switch = math.ceil(epochs / 2)

    def schedule(epoch: int, _current=None) -> float:
        return LEARNING_RATE if epoch < switch else LOWER_LEARNING_RATE

    return schedule


def copy_trainer_weights(trainer: keras.Model, stream_model: keras.Model, stream: str) -> None:
    """Copy the trained last block + head from a (possibly reloaded) trainer into the stream model.

    Layers are matched by name: the last block's layers inside ``<stream>_<backbone>``, the head
    layers at the top level.
    """
    base, block = conv_base_of(stream_model), conv_base_of(trainer)
    for layer in block.layers:
        if layer.weights:
            saved_layer(base, layer.name).set_weights(layer.get_weights())
    trained, target = Head.of(trainer, stream), Head.of(stream_model, stream)
    for source, destination in zip(trained.layers, target.layers, strict=True):
        if source.weights:
            destination.set_weights(source.get_weights())
