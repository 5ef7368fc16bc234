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

from deepfusenet.models.bottleneck import HEAD_DROPOUT, HEAD_UNITS, Head, compile_classifier
from deepfusenet.models.model_io import saved_layer

#: Layer names of the fusion head, reused as they are in the merged ``deepfusenet`` model.
FUSION_CONCAT = "fusion_concat"
FUSION_FC1 = "fusion_fc1"
FUSION_DROPOUT = "fusion_dropout"
PREDICTIONS = "predictions"
FUSION_HEAD_LAYERS = (FUSION_CONCAT, FUSION_FC1, FUSION_DROPOUT, PREDICTIONS)


def stream_embedding_name(stream: str) -> str:
    """``<stream>_stream``, the name of a stream's embedding model inside ``deepfusenet``."""
    return f"{stream}_stream"


def stream_embedding(stream_model: keras.Model, stream: str) -> keras.Model:
    """``<stream>_stream``: raw pixels -> the ``<stream>_fc1`` activations; frozen, shared weights."""
    model = keras.Model(
        stream_model.input,
        Head.of(stream_model, stream).fc1.output,
        name=stream_embedding_name(stream),
    )
    model.trainable = False
    return model


def boundary_embedding(last_block: keras.Model, stream_model: keras.Model, stream: str):
    """Freeze-boundary features -> last block -> flatten -> fc1 (to embed cached features)."""
    inputs = keras.Input(shape=last_block.input.shape[1:], name=f"{stream}_boundary_features")
    head = Head.of(stream_model, stream)
    features = head.fc1(head.flatten(last_block(inputs)))
    return keras.Model(inputs, features, name=f"{stream}_embedding")


def build_fusion_head(n_classes: int, embedding_size: int = HEAD_UNITS) -> keras.Model:
    """``fusion_head``: inputs ``visual_embedding``, ``thermal_embedding`` -> softmax (None, K).

    Parameters
    ----------
    n_classes : number of classes K
    embedding_size : width of each stream embedding (the streams' ``<stream>_fc1`` units)

    Returns
    -------
    keras.Model with layers :data:`FUSION_HEAD_LAYERS`, in that order.

    Examples
    --------
    >>> head = build_fusion_head(n_classes=4)
    >>> head.output.shape, saved_layer(head, FUSION_FC1).units
    ((None, 4), 256)
    """
    visual = keras.Input(shape=(embedding_size,), name="visual_embedding")
    thermal = keras.Input(shape=(embedding_size,), name="thermal_embedding")
    x = layers.Concatenate(name=FUSION_CONCAT)([visual, thermal])
    x = layers.Dense(HEAD_UNITS, activation="relu", name=FUSION_FC1)(x)
    x = layers.Dropout(HEAD_DROPOUT, name=FUSION_DROPOUT)(x)
    outputs = layers.Dense(n_classes, activation="softmax", name=PREDICTIONS, dtype="float32")(x)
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
    fusion_head : a trained :func:`build_fusion_head` model (its layers are reused; it may be
        loaded from ``.keras``)

    Examples
    --------
    >>> from deepfusenet.models.backbone import build_conv_base
    >>> from deepfusenet.models.finetune import build_stream_model
    >>> streams = [
    ...     build_stream_model(build_conv_base("vgg16", s, 32, weights="none"), s, 4)
    ...     for s in ("visual", "thermal")
    ... ]
    >>> model = build_deepfusenet(*streams, build_fusion_head(4))
    >>> sorted(model.input), model.output.shape
    (['thermal', 'visual'], (None, 4))
    """
    shape = visual_model.input.shape[1:]
    visual = keras.Input(shape=shape, name="visual")
    thermal = keras.Input(shape=shape, name="thermal")
    concat, fc1, dropout, predictions = (saved_layer(fusion_head, n) for n in FUSION_HEAD_LAYERS)
    merged = concat(
        [
            stream_embedding(visual_model, "visual")(visual),
            stream_embedding(thermal_model, "thermal")(thermal),
        ]
    )
    outputs = predictions(dropout(fc1(merged)))
    return keras.Model({"visual": visual, "thermal": thermal}, outputs, name="deepfusenet")
