"""Keras model -> ONNX graph with tf2onnx, inputs named and ordered for the robot runtime.

The exported graph takes raw 0-255 float32 pixels on inputs named ``visual`` and/or ``thermal``
(``(batch, S, S, 3)``, NHWC, dynamic batch; preprocessing is inside the model) and returns the
softmax probabilities on one output named ``probabilities``. Two-stream models
(``deepfusenet.keras``, ``safe_cnn.keras``) have both inputs in that order; the fine-tuned
single-stream models one.

The conversion is ``tf2onnx.convert.from_keras`` with an explicit input signature, applied to a
thin wrapper model that fixes input order and output name whatever structure (list or dict) the
trained model was built with. Models trained under ``mixed_bfloat16`` are rebuilt in float32
first (the weights are float32 variables in both), so the ONNX graph is plain float32.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import keras
import onnx
import tensorflow as tf
import tf2onnx
from keras import layers

DEFAULT_OPSET = 17
OUTPUT_NAME = "probabilities"
BATCH_DIM = "batch"
TWO_STREAM_INPUTS = ("visual", "thermal")
EXPECTED_INPUTS = {
    "deepfusenet": TWO_STREAM_INPUTS,
    "safe_cnn": TWO_STREAM_INPUTS,
    "finetune_visual": ("visual",),
    "finetune_thermal": ("thermal",),
    "segmenter": TWO_STREAM_INPUTS,  # any frame size: deepfusenet.export.segmenter_export
}


class ConversionError(RuntimeError):
    """tf2onnx could not convert the model; the message names the op and the Keras layer."""


def model_kind_from_filename(name: str) -> str | None:
    """``RUN/<kind>.keras`` -> ``kind`` when it is a known run-folder model, else None."""
    stem = name.rsplit("/", 1)[-1].removesuffix(".keras")
    return stem if stem in EXPECTED_INPUTS else None


def input_names(model: keras.Model) -> list[str]:
    """Names of a Keras model's inputs, in the model's own order."""
    return [tensor.name.split(":")[0] for tensor in model.inputs]


def check_inputs(model: keras.Model, expected: Sequence[str], source: str = "model") -> int:
    """Check a model has exactly the ``expected`` inputs, each ``(None, S, S, 3)``; return ``S``.

    Raises
    ------
    ValueError
        Inputs missing or extra (the message lists what was found), non-square or non-RGB shapes,
        or inputs of different sizes.
    """
    names = input_names(model)
    if sorted(names) != sorted(expected):
        raise ValueError(
            f"{source} has inputs {names}; expected inputs named {list(expected)} "
            "(build the model with keras.Input(..., name='visual') / name='thermal', as "
            "train.py does, or pick the matching --kind)"
        )
    sizes = set()
    for tensor in model.inputs:
        shape = tuple(tensor.shape)
        name = tensor.name.split(":")[0]
        if len(shape) != 4 or shape[3] != 3 or shape[1] is None or shape[1] != shape[2]:
            raise ValueError(
                f"{source}: input {name!r} has shape {shape}; expected (None, S, S, 3) raw RGB "
                "pixels with a fixed square size S"
            )
        sizes.add(int(shape[1]))
    if len(sizes) != 1:
        raise ValueError(f"{source}: inputs have different sizes {sorted(sizes)}; expected one S")
    return sizes.pop()


def _all_layers(model: keras.Model) -> list[keras.layers.Layer]:
    found = []
    for layer in model.layers:
        found.append(layer)
        if isinstance(layer, keras.Model):
            found.extend(_all_layers(layer))
    return found


def uses_reduced_precision(model: keras.Model) -> bool:
    """True when any layer computes in a dtype other than float32 (e.g. ``mixed_bfloat16``)."""
    return any(
        getattr(layer.dtype_policy, "compute_dtype", "float32") != "float32"
        for layer in _all_layers(model)
    )


def _float32_config(node: Any) -> Any:
    if isinstance(node, dict):
        if node.get("class_name") == "DTypePolicy" or node.get("class_name") == "FloatDTypePolicy":
            return "float32"
        return {key: _float32_config(value) for key, value in node.items()}
    if isinstance(node, list):
        return [_float32_config(item) for item in node]
    if isinstance(node, str) and node in ("mixed_bfloat16", "mixed_float16", "bfloat16", "float16"):
        return "float32"
    return node


def float32_model(model: keras.Model) -> keras.Model:
    """The same model computing in float32 (the model itself when it already does).

    Rebuilds the model from its config with every dtype policy set to ``float32`` and copies the
    weights (variables are float32 under mixed precision policies, so nothing is lost).

    Raises
    ------
    ValueError
        The model cannot be rebuilt from its config (a custom layer without ``get_config``).
    """
    if not uses_reduced_precision(model):
        return model
    config = _float32_config(model.get_config())
    try:
        rebuilt = model.__class__.from_config(config)
        rebuilt.set_weights(model.get_weights())
    except Exception as error:  # Keras raises many types from from_config
        raise ValueError(
            f"model {model.name!r} computes in reduced precision and could not be rebuilt in "
            f"float32 for ONNX ({type(error).__name__}: {error}); re-save it under the float32 "
            "policy or export with the layer's get_config fixed"
        ) from error
    return rebuilt


def _wrapper(model: keras.Model, names: Sequence[str], image_size: int) -> keras.Model:
    """Inputs in ``names`` order (whatever the model's own structure), output ``probabilities``."""
    inputs = [
        keras.Input((image_size, image_size, 3), name=name, dtype="float32") for name in names
    ]
    # Keras 3 maps a dict onto a functional model's inputs by name, whatever its structure.
    feed = inputs[0] if len(inputs) == 1 else dict(zip(names, inputs, strict=True))
    outputs = layers.Identity(name=OUTPUT_NAME, dtype="float32")(model(feed))
    return keras.Model(inputs, outputs, name="export_wrapper")


def input_signature(names: Sequence[str], image_size: int) -> list[tf.TensorSpec]:
    """The explicit tf2onnx signature: one ``(None, S, S, 3)`` float32 spec per named input."""
    return [tf.TensorSpec((None, image_size, image_size, 3), tf.float32, name=n) for n in names]


def unsupported_nodes(model_proto: onnx.ModelProto) -> list[tuple[str, str]]:
    """``(node name, op type)`` of nodes that are not ONNX operators (tf2onnx left them as TF ops)."""
    return [
        (node.name, node.op_type)
        for node in model_proto.graph.node
        if not onnx.defs.has(node.op_type, node.domain)
    ]


def layer_of_node(node_name: str, layer_names: Sequence[str]) -> str | None:
    """The Keras layer a converted node came from, judged by its scope path (``a/layer_1/Op``)."""
    known = set(layer_names)
    for part in reversed(node_name.split("/")[:-1]):
        if part in known:
            return part
        base = re.sub(r"_\d+$", "", part)
        if base in known:
            return base
    return None


def _describe_failure(error: Exception, model: keras.Model) -> str:
    text = str(error)
    names = [layer.name for layer in _all_layers(model)]
    ops = re.findall(r"\[([^\]:]+): (\w+)\]", text)  # tf2onnx's "[scope/name: OpType]"
    if ops:
        node, op = ops[0]
        return f"op {op} (node {node}) of Keras layer {layer_of_node(node, names)!r}: {text}"
    layer = next((name for name in names if re.search(rf"\b{re.escape(name)}(_\d+)?/", text)), None)
    return f"Keras layer {layer!r}: {text}" if layer else text


def _name_batch_dimension(model_proto: onnx.ModelProto) -> None:
    for value in [*model_proto.graph.input, *model_proto.graph.output]:
        dim = value.type.tensor_type.shape.dim[0]
        dim.ClearField("dim_value")
        dim.dim_param = BATCH_DIM


def keras_to_onnx(
    model: keras.Model,
    *,
    expected_inputs: Sequence[str] = TWO_STREAM_INPUTS,
    opset: int = DEFAULT_OPSET,
    source: str = "model",
) -> onnx.ModelProto:
    """Convert a Keras model to ONNX (inputs ``expected_inputs`` in order, output ``probabilities``).

    Parameters
    ----------
    model : a functional Keras model with inputs named ``expected_inputs``, each ``(None, S, S, 3)``
        float32 raw pixels, and a softmax output ``(None, n_classes)``
    expected_inputs : ``("visual", "thermal")`` (two-stream) or one of them
    opset : ONNX opset (default 17)
    source : name used in messages (the model file)

    Returns
    -------
    onnx.ModelProto with a symbolic ``batch`` dimension and no metadata yet.

    Raises
    ------
    ValueError
        Wrong inputs (see :func:`check_inputs`) or a reduced-precision model that cannot be rebuilt.
    ConversionError
        tf2onnx failed or left ops that ONNX does not have; the message names op and layer.
    """
    image_size = check_inputs(model, expected_inputs, source)
    model = float32_model(model)
    wrapper = _wrapper(model, expected_inputs, image_size)
    try:
        model_proto, _ = tf2onnx.convert.from_keras(
            wrapper, input_signature=input_signature(expected_inputs, image_size), opset=opset
        )
    except Exception as error:  # tf2onnx raises bare Exceptions of many kinds
        raise ConversionError(
            f"tf2onnx {tf2onnx.__version__} failed to convert {source} at opset {opset}: "
            f"{_describe_failure(error, model)}"
        ) from error
    left = unsupported_nodes(model_proto)
    if left:
        names = [layer.name for layer in _all_layers(model)]
        described = ", ".join(
            f"op {op} (node {node}, Keras layer {layer_of_node(node, names)!r})"
            for node, op in left
        )
        raise ConversionError(
            f"tf2onnx {tf2onnx.__version__} could not convert {source} at opset {opset}: {described} "
            "has no ONNX equivalent; replace that layer with standard Keras layers or try another "
            "--opset"
        )
    outputs = [value.name for value in model_proto.graph.output]
    if outputs != [OUTPUT_NAME]:
        raise ConversionError(
            f"{source}: converted graph has outputs {outputs}, expected one output"
        )
    _name_batch_dimension(model_proto)
    return model_proto


def library_versions() -> dict[str, str]:
    """Versions of the libraries an export depends on (imports TensorFlow: exporter only)."""
    import keras
    import onnx
    import onnxruntime
    import tensorflow as tf
    import tf2onnx

    return {
        "keras": keras.__version__,
        "tensorflow": tf.__version__,
        "tf2onnx": tf2onnx.__version__,
        "onnx": onnx.__version__,
        "onnxruntime": onnxruntime.__version__,
    }
