"""Keras -> ONNX conversion on tiny models with the run folder's input contract (32 px)."""

from __future__ import annotations

import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import keras  # noqa: E402
import numpy as np  # noqa: E402
import onnx  # noqa: E402
import onnxruntime  # noqa: E402
import pytest  # noqa: E402
import tensorflow as tf  # noqa: E402
from keras import layers  # noqa: E402

from deepfusenet.export.onnx_export import (  # noqa: E402
    ConversionError,
    check_inputs,
    float32_model,
    keras_to_onnx,
    layer_of_node,
    model_kind_from_filename,
    uses_reduced_precision,
)

SIZE = 32
CLASSES = 4


def tiny_stream(inputs, stream: str, dtype: str = "float32"):
    """Raw pixels -> scaled -> two small convs -> pooled features, layers named after the stream."""
    x = layers.Rescaling(1.0 / 255.0, name=f"{stream}_scale", dtype=dtype)(inputs)
    x = layers.Conv2D(8, 3, activation="relu", name=f"{stream}_conv1", dtype=dtype)(x)
    x = layers.MaxPooling2D(2, name=f"{stream}_pool", dtype=dtype)(x)
    x = layers.Conv2D(8, 3, activation="relu", name=f"{stream}_conv2", dtype=dtype)(x)
    return layers.GlobalAveragePooling2D(name=f"{stream}_gap", dtype=dtype)(x)


def tiny_two_stream(structure: str = "dict", dtype: str = "float32", seed: int = 0):
    """A two-input model with DeepFuseNet's contract: inputs visual/thermal, softmax out."""
    keras.utils.set_random_seed(seed)
    visual = keras.Input((SIZE, SIZE, 3), name="visual")
    thermal = keras.Input((SIZE, SIZE, 3), name="thermal")
    merged = layers.Concatenate(name="fusion_concat", dtype=dtype)(
        [tiny_stream(visual, "visual", dtype), tiny_stream(thermal, "thermal", dtype)]
    )
    x = layers.Dense(16, activation="relu", name="fusion_fc1", dtype=dtype)(merged)
    outputs = layers.Dense(CLASSES, activation="softmax", name="predictions", dtype="float32")(x)
    if structure == "dict":
        return keras.Model({"visual": visual, "thermal": thermal}, outputs, name="deepfusenet")
    if structure == "reversed":
        return keras.Model([thermal, visual], outputs, name="deepfusenet")
    return keras.Model([visual, thermal], outputs, name="deepfusenet")


def pixels(n: int = 6, seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    shape = (n, SIZE, SIZE, 3)
    return {name: rng.uniform(0, 255, shape).astype(np.float32) for name in ("visual", "thermal")}


def run_onnx(model_proto, feeds):
    session = onnxruntime.InferenceSession(
        model_proto.SerializeToString(), providers=["CPUExecutionProvider"]
    )
    return session.run(None, {inp.name: feeds[inp.name] for inp in session.get_inputs()})[0]


@pytest.mark.parametrize("structure", ["dict", "list", "reversed"])
def test_two_stream_model_converts_and_matches_keras(structure):
    model = tiny_two_stream(structure)
    proto = keras_to_onnx(model, opset=17)
    assert [value.name for value in proto.graph.input] == ["visual", "thermal"]
    assert [value.name for value in proto.graph.output] == ["probabilities"]
    dims = proto.graph.input[0].type.tensor_type.shape.dim
    assert dims[0].dim_param == "batch" and [d.dim_value for d in dims[1:]] == [SIZE, SIZE, 3]
    assert next(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) == 17
    feeds = pixels()
    expected = model.predict(feeds, verbose=0)
    got = run_onnx(proto, feeds)
    np.testing.assert_allclose(got, expected, atol=1e-5)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, rtol=1e-5)


def test_inputs_are_not_swapped():
    """Different pixels on each input must give the same answer as Keras fed by name."""
    model = tiny_two_stream("reversed", seed=3)
    feeds = pixels(4, seed=5)
    got = run_onnx(keras_to_onnx(model), feeds)
    np.testing.assert_allclose(got, model.predict(feeds, verbose=0), atol=1e-5)
    swapped = {"visual": feeds["thermal"], "thermal": feeds["visual"]}
    assert np.abs(got - model.predict(swapped, verbose=0)).max() > 1e-4


def test_single_stream_model_converts():
    keras.utils.set_random_seed(0)
    visual = keras.Input((SIZE, SIZE, 3), name="visual")
    outputs = layers.Dense(3, activation="softmax")(tiny_stream(visual, "visual"))
    model = keras.Model(visual, outputs, name="finetune_visual")
    proto = keras_to_onnx(model, expected_inputs=("visual",))
    assert [value.name for value in proto.graph.input] == ["visual"]
    feeds = pixels(3)
    np.testing.assert_allclose(
        run_onnx(proto, feeds), model.predict(feeds["visual"], verbose=0), atol=1e-5
    )


def test_model_without_the_named_inputs_is_refused():
    a = keras.Input((SIZE, SIZE, 3), name="rgb")
    b = keras.Input((SIZE, SIZE, 3), name="ir")
    outputs = layers.Dense(2, activation="softmax")(layers.Flatten()(layers.Concatenate()([a, b])))
    with pytest.raises(ValueError, match=r"has inputs \['rgb', 'ir'\]; expected inputs named"):
        keras_to_onnx(keras.Model([a, b], outputs))


def test_non_square_input_is_refused():
    a = keras.Input((SIZE, 2 * SIZE, 3), name="visual")
    b = keras.Input((SIZE, 2 * SIZE, 3), name="thermal")
    outputs = layers.Dense(2)(layers.Flatten()(layers.Concatenate()([a, b])))
    with pytest.raises(ValueError, match=r"expected \(None, S, S, 3\)"):
        check_inputs(keras.Model([a, b], outputs), ("visual", "thermal"))


class IncompleteGamma(layers.Layer):
    """A layer whose TF op (Igamma) has no ONNX equivalent in tf2onnx 1.17."""

    def call(self, x):
        return tf.math.igamma(x + 1.0, x + 2.0)


def test_unconvertible_op_names_op_and_layer():
    visual = keras.Input((8, 8, 3), name="visual")
    thermal = keras.Input((8, 8, 3), name="thermal")
    odd = IncompleteGamma(name="odd_gamma")(visual)
    x = layers.Concatenate()([layers.Flatten()(odd), layers.Flatten()(thermal)])
    model = keras.Model([visual, thermal], layers.Dense(2, activation="softmax")(x))
    with pytest.raises(ConversionError, match=r"op Igamma .*Keras layer 'odd_gamma'"):
        keras_to_onnx(model)


def test_bfloat16_model_is_exported_as_float32():
    model = tiny_two_stream("dict", dtype="mixed_bfloat16", seed=2)
    assert uses_reduced_precision(model)
    as_float = float32_model(model)
    assert not uses_reduced_precision(as_float)
    proto = keras_to_onnx(model)
    reduced = {onnx.TensorProto.BFLOAT16, onnx.TensorProto.FLOAT16}
    assert not reduced & {init.data_type for init in proto.graph.initializer}
    casts = [a.i for n in proto.graph.node if n.op_type == "Cast" for a in n.attribute]
    assert not reduced & set(casts)  # converted as is, tf2onnx casts to and from 16-bit floats
    feeds = pixels(4)
    got = run_onnx(proto, feeds)
    np.testing.assert_allclose(got, as_float.predict(feeds, verbose=0), atol=1e-5)
    # the bf16 model itself rounds to ~3 significant digits; float32 is close to it, not equal
    assert np.abs(got - model.predict(feeds, verbose=0)).max() < 0.05


def test_helpers():
    assert model_kind_from_filename("run/safe_cnn.keras") == "safe_cnn"
    assert model_kind_from_filename("mine.keras") is None
    names = ["visual_conv1", "fusion_fc1"]
    assert (
        layer_of_node("export_wrapper_1/deepfusenet_1/visual_conv1_1/Relu", names) == "visual_conv1"
    )
    assert layer_of_node("a/b/Relu", names) is None
