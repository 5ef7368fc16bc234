"""Fine-tuning one stream (dissertation A.13), with the frozen prefix run only once.

The stream model (saved as ``finetune_<stream>.keras``)::

    <stream> (None, S, S, 3) raw 0-255 -> <stream>_caffe_preprocess -> <stream>_<backbone>
        (lower layers frozen, last conv block trainable) -> <stream>_flatten -> <stream>_fc1
        (Dense 256 relu) -> <stream>_dropout -> <stream>_predictions (softmax)

Its head starts from the bottleneck stage's top model; optimiser SGD, momentum 0.5, learning
rate 5e-4 for the first half of the epochs, then 5e-5 ("small learning rates, then lower").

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

from deepfusenet.models.backbone import caffe_preprocess_layer
from deepfusenet.models.bottleneck import apply_layers, compile_classifier, head_layers

LEARNING_RATE = 5e-4
LOWER_LEARNING_RATE = 5e-5
MOMENTUM = 0.5


def build_stream_model(base: keras.Model, stream: str, n_classes: int) -> keras.Model:
    """``finetune_<stream>``: raw pixels -> preprocessing -> ``base`` -> a new head (see module)."""
    inputs = keras.Input(shape=base.input.shape[1:], name=stream)
    x = base(caffe_preprocess_layer(f"{stream}_caffe_preprocess")(inputs))
    outputs = apply_layers(x, head_layers(stream, n_classes))
    return keras.Model(inputs, outputs, name=f"finetune_{stream}")


def stream_head(stream_model: keras.Model, stream: str) -> list[keras.layers.Layer]:
    """The head layers of a stream model, in order."""
    names = ("flatten", "fc1", "dropout", "predictions")
    return [stream_model.get_layer(f"{stream}_{name}") for name in names]


def build_trainer(last_block: keras.Model, stream_model: keras.Model, stream: str) -> keras.Model:
    """Freeze-boundary features -> last block -> head; layers shared with ``stream_model``.

    Returns
    -------
    keras.Model ``finetune_<stream>_trainer`` with input ``<stream>_boundary_features``.
    """
    inputs = keras.Input(shape=last_block.input.shape[1:], name=f"{stream}_boundary_features")
    outputs = apply_layers(last_block(inputs), stream_head(stream_model, stream))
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
    base = next(layer for layer in stream_model.layers if isinstance(layer, keras.Model))
    block = next(layer for layer in trainer.layers if isinstance(layer, keras.Model))
    for layer in block.layers:
        if layer.weights:
            base.get_layer(layer.name).set_weights(layer.get_weights())
    for layer in stream_head(trainer, stream):
        if layer.weights:
            stream_model.get_layer(layer.name).set_weights(layer.get_weights())
