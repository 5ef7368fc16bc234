"""DeepFuseNet (dissertation A.14): the two fine-tuned streams merged into one classifier.

Two fusion heads (``fusion_level``):

``features`` (the kit's)::

    visual  (None, S, S, 3) raw 0-255 -> visual_stream  (fine-tuned, frozen) -> (None, 256)
    thermal (None, S, S, 3) raw 0-255 -> thermal_stream (fine-tuned, frozen) -> (None, 256)
        -> fusion_concat (512) -> fusion_fc1 Dense 256 relu -> fusion_dropout 0.5
        -> predictions softmax (None, K)

  Each stream contributes its ``<stream>_fc1`` activations (the fine-tuned model without its
  softmax).

``probabilities`` (A.14 as written: ``Concatenate()([model1.output, model2.output])`` ->
``Dense(3, relu)`` -> ``Dense(3, softmax)``)::

    visual, thermal -> <stream>_stream (the whole fine-tuned model) -> (None, K) softmax each
        -> fusion_concat (2K) -> fusion_fc1 Dense K relu -> predictions softmax (None, K)

The fusion head alone is trained on stream embeddings of the cached augmented copies (so the two
VGG16s are not run every epoch); :func:`build_joint_trainer` also trains each stream's last
block and head with it, on the cached freeze-boundary features (A.14 keeps block 5 and the heads
trainable), and :func:`copy_joint_weights` writes the trained layers back into the stream models.
"""

from __future__ import annotations

import keras
from keras import layers

from deepfusenet.models.bottleneck import HEAD_DROPOUT, HEAD_UNITS, Head, compile_classifier
from deepfusenet.models.logit_carry import carry_logits
from deepfusenet.models.model_io import saved_layer

#: Layer names of the fusion head, reused as they are in the merged ``deepfusenet`` model.
FUSION_CONCAT = "fusion_concat"
FUSION_FC1 = "fusion_fc1"
FUSION_DROPOUT = "fusion_dropout"
PREDICTIONS = "predictions"
FUSION_HEAD_LAYERS = (FUSION_CONCAT, FUSION_FC1, FUSION_DROPOUT, PREDICTIONS)
#: the layers of the ``probabilities`` head (A.14: no dropout)
PROBABILITY_HEAD_LAYERS = (FUSION_CONCAT, FUSION_FC1, PREDICTIONS)
FUSION_LEVELS = ("features", "probabilities")
FUSION_HEAD = "fusion_head"
JOINT_TRAINER = "fusion_joint"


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


def stream_probabilities(stream_model: keras.Model, stream: str) -> keras.Model:
    """``<stream>_stream``: raw pixels -> the stream's softmax (A.14's ``model<i>.output``); frozen."""
    model = keras.Model(stream_model.input, stream_model.output, name=stream_embedding_name(stream))
    model.trainable = False
    return model


def boundary_embedding(
    last_block: keras.Model, stream_model: keras.Model, stream: str, level: str = "features"
):
    """Freeze-boundary features -> last block -> flatten -> fc1 (to embed cached features);
    ``level="probabilities"``: on to the stream's softmax (A.14's fusion inputs)."""
    inputs = keras.Input(shape=last_block.input.shape[1:], name=f"{stream}_boundary_features")
    head = Head.of(stream_model, stream)
    features = head.embed(last_block(inputs))
    if level == "probabilities":
        features = head.predictions(head.dropout(features))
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
        {"visual_embedding": visual, "thermal_embedding": thermal}, outputs, name=FUSION_HEAD
    )


def build_probability_fusion_head(n_classes: int) -> keras.Model:
    """``fusion_head`` of A.14: inputs ``visual_probabilities``, ``thermal_probabilities`` (None, K)
    -> concat (2K) -> Dense K relu -> Dense K softmax.

    Examples
    --------
    >>> head = build_probability_fusion_head(n_classes=3)
    >>> head.output.shape, saved_layer(head, FUSION_FC1).units, fusion_level(head)
    ((None, 3), 3, 'probabilities')
    """
    visual = keras.Input(shape=(n_classes,), name="visual_probabilities")
    thermal = keras.Input(shape=(n_classes,), name="thermal_probabilities")
    x = layers.Concatenate(name=FUSION_CONCAT)([visual, thermal])
    x = layers.Dense(n_classes, activation="relu", name=FUSION_FC1)(x)
    outputs = layers.Dense(n_classes, activation="softmax", name=PREDICTIONS, dtype="float32")(x)
    return keras.Model(
        {"visual_probabilities": visual, "thermal_probabilities": thermal},
        outputs,
        name=FUSION_HEAD,
    )


def fusion_level(fusion_head: keras.Model) -> str:
    """``probabilities`` for an A.14 head (:func:`build_probability_fusion_head`), else
    ``features``; also for a head loaded from ``.keras``."""
    names = {layer.name for layer in fusion_head.layers}
    return "probabilities" if "visual_probabilities" in names else "features"


def _fusion_input_name(stream: str, level: str) -> str:
    return f"{stream}_{'probabilities' if level == 'probabilities' else 'embedding'}"


def build_joint_trainer(
    last_blocks: dict[str, keras.Model],
    stream_models: dict[str, keras.Model],
    fusion_head: keras.Model,
) -> keras.Model:
    """``fusion_joint``: both streams' freeze-boundary features -> last blocks -> heads -> fusion.

    Parameters
    ----------
    last_blocks : ``{stream: last block}`` (:func:`~deepfusenet.models.backbone.split_at_freeze_boundary`
        of each stream model's conv base; its trainable layers train here)
    stream_models : ``{stream: fine-tuned stream model}`` (their head layers are reused)
    fusion_head : :func:`build_fusion_head` (the streams' fc1 feed it) or
        :func:`build_probability_fusion_head` (their softmax outputs feed it)

    Returns
    -------
    keras.Model with inputs ``<stream>_boundary_features``; layers shared with the arguments, so
    training it trains them (:func:`copy_joint_weights` copies from a reloaded checkpoint).

    Examples
    --------
    >>> from deepfusenet.models.backbone import build_conv_base, split_at_freeze_boundary
    >>> from deepfusenet.models.finetune import build_stream_model
    >>> bases = {s: build_conv_base("vgg16", s, 32, weights="none") for s in ("visual", "thermal")}
    >>> streams = {s: build_stream_model(b, s, 3) for s, b in bases.items()}
    >>> blocks = {s: split_at_freeze_boundary(b, "vgg16")[1] for s, b in bases.items()}
    >>> joint = build_joint_trainer(blocks, streams, build_probability_fusion_head(3))
    >>> sorted(joint.input), joint.output.shape
    (['thermal_boundary_features', 'visual_boundary_features'], (None, 3))
    """
    level = fusion_level(fusion_head)
    inputs, fused = {}, {}
    for stream in ("visual", "thermal"):
        block = last_blocks[stream]
        name = f"{stream}_boundary_features"
        inputs[name] = keras.Input(shape=block.input.shape[1:], name=name)
        head = Head.of(stream_models[stream], stream)
        x = head.embed(block(inputs[name]))
        if level == "probabilities":
            x = head.predictions(head.dropout(x))
        fused[_fusion_input_name(stream, level)] = x
    return keras.Model(inputs, fusion_head(fused), name=JOINT_TRAINER)


def copy_joint_weights(
    joint: keras.Model, stream_models: dict[str, keras.Model], base_names: dict[str, str]
) -> keras.Model:
    """Copy a (possibly reloaded) joint trainer's last blocks and heads into the stream models.

    Parameters
    ----------
    joint : :func:`build_joint_trainer`'s model
    stream_models : ``{stream: stream model}`` to update in place
    base_names : ``{stream: conv base name}`` (``visual_vgg16``; its last block is
        ``<name>_last_block`` in ``joint``)

    Returns
    -------
    The joint trainer's fusion head (to build :func:`build_deepfusenet` with).
    """
    from deepfusenet.models.bottleneck import head_layer_name
    from deepfusenet.models.finetune import conv_base_of

    present = {layer.name for layer in joint.layers}
    for stream, model in stream_models.items():
        base = conv_base_of(model)
        block = saved_layer(joint, f"{base_names[stream]}_last_block")
        for layer in block.layers:
            if layer.weights:
                saved_layer(base, layer.name).set_weights(layer.get_weights())
        for part in ("fc1", "predictions"):
            name = head_layer_name(stream, part)
            if name in present:
                saved_layer(model, name).set_weights(saved_layer(joint, name).get_weights())
    return saved_layer(joint, FUSION_HEAD)


def init_fusion_from_streams(fusion_head: keras.Model, stream_models: dict[str, keras.Model]):
    """Start a ``features`` fusion head as the product of the two streams' softmax outputs.

    The first 2K units of ``fusion_fc1`` carry the visual stream's logits (its
    ``<stream>_predictions`` kernel applied to its embedding) signed through the relu, the next
    2K the thermal stream's (:func:`deepfusenet.models.logit_carry.carry_logits`); ``predictions``
    adds them per class, so the head starts out as ``softmax(z_visual + z_thermal)`` and training
    moves on from the streams' own decision instead of from random weights. The other units keep
    their random initialisation with zero weight into ``predictions``, free to learn.

    Parameters
    ----------
    fusion_head : :func:`build_fusion_head` with ``fusion_fc1`` of at least 4K units
    stream_models : ``{stream: fine-tuned stream model}`` (their heads give the logits)

    Raises
    ------
    ValueError
        A ``probabilities`` head, or ``fusion_fc1`` narrower than 4K units.
    """
    fc1, predictions = saved_layer(fusion_head, FUSION_FC1), saved_layer(fusion_head, PREDICTIONS)
    inputs, units = fc1.kernel.shape
    n_classes = predictions.kernel.shape[1]
    if fusion_level(fusion_head) != "features" or units < 4 * n_classes:
        raise ValueError(
            f"init_fusion_from_streams needs a features fusion head with >= {4 * n_classes} "
            f"fusion_fc1 units; got {fusion_level(fusion_head)} with {units}"
        )
    width = inputs // 2
    sources = [
        (
            slice(index * width, (index + 1) * width),
            *Head.of(stream_models[stream], stream).predictions.get_weights(),
        )
        for index, stream in enumerate(("visual", "thermal"))
    ]
    carry_logits(fc1, predictions, sources)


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
    fusion_head : a trained :func:`build_fusion_head` or :func:`build_probability_fusion_head`
        model (its layers are reused; it may be loaded from ``.keras``)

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
    if fusion_level(fusion_head) == "probabilities":
        names, streams = PROBABILITY_HEAD_LAYERS, stream_probabilities
    else:
        names, streams = FUSION_HEAD_LAYERS, stream_embedding
    concat, *rest = (saved_layer(fusion_head, n) for n in names)
    x = concat(
        [streams(visual_model, "visual")(visual), streams(thermal_model, "thermal")(thermal)]
    )
    for layer in rest:
        x = layer(x)
    outputs = x
    return keras.Model({"visual": visual, "thermal": thermal}, outputs, name="deepfusenet")
