"""DeepFuseNet (dissertation A.14): the two fine-tuned streams merged into one classifier.

::

    visual  (None, S, S, 3) raw 0-255 -> visual_stream  (fine-tuned, frozen) -> (None, 256)
    thermal (None, S, S, 3) raw 0-255 -> thermal_stream (fine-tuned, frozen) -> (None, 256)
        -> fusion_concat (512) -> fusion_fc1 Dense 256 relu -> fusion_dropout 0.5
        -> predictions softmax (None, K)

Each stream contributes its ``<stream>_fc1`` activations (the fine-tuned model without its
softmax). The streams stay frozen in this stage: only the fusion head is trained, on stream
embeddings of the cached augmented copies (so the two VGG16s are not run every epoch).
"""

from __future__ import annotations

import keras
from keras import layers

from deepfusenet.models.bottleneck import HEAD_DROPOUT, HEAD_UNITS, compile_classifier
from deepfusenet.models.finetune import stream_head


def stream_embedding(stream_model: keras.Model, stream: str) -> keras.Model:
    """``<stream>_stream``: raw pixels -> the ``<stream>_fc1`` activations; frozen, shared weights."""
    model = keras.Model(
        stream_model.input, stream_model.get_layer(f"{stream}_fc1").output, name=f"{stream}_stream"
    )
    model.trainable = False
    return model


def boundary_embedding(last_block: keras.Model, stream_model: keras.Model, stream: str):
    """Freeze-boundary features -> last block -> flatten -> fc1 (to embed cached features)."""
    inputs = keras.Input(shape=last_block.input.shape[1:], name=f"{stream}_boundary_features")
    flatten, fc1 = stream_head(stream_model, stream)[:2]
    return keras.Model(inputs, fc1(flatten(last_block(inputs))), name=f"{stream}_embedding")


def build_fusion_head(n_classes: int, embedding_size: int = HEAD_UNITS) -> keras.Model:
    """``fusion_head``: inputs ``visual_embedding``, ``thermal_embedding`` -> softmax (None, K)."""
    visual = keras.Input(shape=(embedding_size,), name="visual_embedding")
    thermal = keras.Input(shape=(embedding_size,), name="thermal_embedding")
    x = layers.Concatenate(name="fusion_concat")([visual, thermal])
    x = layers.Dense(HEAD_UNITS, activation="relu", name="fusion_fc1")(x)
    x = layers.Dropout(HEAD_DROPOUT, name="fusion_dropout")(x)
    outputs = layers.Dense(n_classes, activation="softmax", name="predictions", dtype="float32")(x)
    return keras.Model(
        {"visual_embedding": visual, "thermal_embedding": thermal}, outputs, name="fusion_head"
    )


def compile_fusion_head(model: keras.Model, learning_rate: float = 1e-3) -> keras.Model:
    """Adam, sparse categorical cross-entropy, accuracy."""
    return compile_classifier(model, keras.optimizers.Adam(learning_rate))


def build_deepfusenet(
    visual_model: keras.Model, thermal_model: keras.Model, fusion_head: keras.Model
) -> keras.Model:
    """The merged model ``deepfusenet``: inputs ``visual``, ``thermal`` raw 0-255 -> softmax.

    Parameters
    ----------
    visual_model, thermal_model : the fine-tuned stream models (``finetune_<stream>``)
    fusion_head : a trained :func:`build_fusion_head` model (its layers are reused)
    """
    shape = visual_model.input.shape[1:]
    visual = keras.Input(shape=shape, name="visual")
    thermal = keras.Input(shape=shape, name="thermal")
    merged = fusion_head.get_layer("fusion_concat")(
        [
            stream_embedding(visual_model, "visual")(visual),
            stream_embedding(thermal_model, "thermal")(thermal),
        ]
    )
    x = fusion_head.get_layer("fusion_fc1")(merged)
    x = fusion_head.get_layer("fusion_dropout")(x)
    outputs = fusion_head.get_layer("predictions")(x)
    return keras.Model({"visual": visual, "thermal": thermal}, outputs, name="deepfusenet")
