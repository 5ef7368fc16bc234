"""The exporter on the kit's real architectures at a small input size (random initialisation).

Each model (two-stream VGG16 DeepFuseNet, a fine-tuned VGG16 stream, SAFE-CNN with its Resizing
layer, a fine-tuned ResNet50 stream) goes through the exporter's own float32 and int8 steps
(:func:`export_onnx_fp32`, :func:`export_onnx_int8`); the test then checks independently that
onnxruntime reproduces Keras within 1e-4, that the int8 graph is QDQ with int8 weights on every
convolution / matrix product except the float-kept layers (found by their real node names), and
that int8 agrees with float32. The heads are given a spread of answers first (random VGG16s
say ~1/K for every input), so that parity and agreement are measured on distinct probabilities.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import keras
import numpy as np
import onnx
import pytest
from onnx import TensorProto

from deepfusenet.export import exporter
from deepfusenet.export.onnx_export import layer_of_node
from deepfusenet.export.quantize import compare_probabilities, load_session, run_session
from deepfusenet.models.autoencoder import (
    build_autoencoder,
    build_safe_cnn,
    encoder_from_autoencoder,
)
from deepfusenet.models.backbone import build_conv_base, freeze_lower_layers
from deepfusenet.models.finetune import build_stream_model
from deepfusenet.models.fusion import build_deepfusenet, build_fusion_head
from deepfusenet.models.model_io import saved_layer
from deepfusenet.runtime.onnx_metadata import ModelInfo
from preprocessing.image_io import THERMAL_NORMALISATION

pytestmark = pytest.mark.slow  # ~15-40 s per model: tf2onnx on 15-25 M parameters

SIZE = 32
SAFE_SIZE = 40  # resized to a 16 px code input: a non-integer ratio (2.5), as 224 -> 64 is
CLASSES = ("soil", "weed", "crop")
PARITY = 1e-4
# int8 (default portable scheme, 7-bit weights) vs float32 on the 16 pairs, measured on an AVX2
# EPYC without VNNI: top-1 agreement 100 % for DeepFuseNet, fine-tuned VGG16 and SAFE-CNN, mean
# |diff| 0.013 / 0.018 / 0.028. Full-range weights (vnni scheme) saturate on that CPU: 93.8 %,
# 87.5 %, 25 % (mean |diff| 0.063 / 0.067 / 0.27), which these asserts refuse. Every pair whose
# float32 winner leads by CONFIDENT must keep its winner.
MIN_AGREEMENT = 0.85
CONFIDENT = 0.25
MATRIX_OPS = ("Conv", "MatMul", "Gemm")


def stream(backbone: str, name: str) -> keras.Model:
    base = build_conv_base(backbone, name, SIZE, weights="none")
    freeze_lower_layers(base, backbone)
    return build_stream_model(base, name, len(CLASSES))


@pytest.fixture(scope="module")
def vgg_streams() -> dict[str, keras.Model]:
    keras.utils.set_random_seed(0)
    return {name: stream("vgg16", name) for name in ("visual", "thermal")}


def tinted_pairs(n: int, size: int, names, seed: int) -> dict[str, np.ndarray]:
    """Smooth images, one colour and brightness per image: inputs a random network tells apart."""
    rng = np.random.default_rng(seed)
    feeds = {}
    for name in names:
        noise = rng.uniform(0, 255, (n, size, size, 3)).astype(np.float32)
        tint = rng.uniform(0, 255, (n, 1, 1, 3)).astype(np.float32)
        blurred = np.stack([cv2.GaussianBlur(image, (5, 5), 1.5) for image in noise])
        feeds[name] = 0.3 * blurred + 0.7 * tint
    return feeds


def keras_feed(feeds):
    return exporter.keras_inputs(feeds)


def spread_the_head(model: keras.Model, layer: str, feeds, logit_std: float = 2.0) -> None:
    """Rescale the softmax layer ``layer`` so that its answers differ between inputs.

    From the probabilities, ``log p`` minus its class mean is the logits up to a per-row
    constant; scaling the kernel by ``k`` and setting the bias to minus ``k`` times their mean
    over the inputs centres the logits at a spread of ``logit_std`` (the layer's bias starts 0).
    """
    head = saved_layer(model, layer)
    kernel, bias = head.get_weights()
    assert not bias.any()
    logp = np.log(model.predict(keras_feed(feeds), verbose=0).astype(np.float64))
    logits = logp - logp.mean(axis=1, keepdims=True)
    centred = logits - logits.mean(axis=0)
    k = logit_std / max(centred.std(), 1e-12)
    head.set_weights([kernel * k, (-k * logits.mean(axis=0)).astype(np.float32)])


def build(kind: str, vgg_streams) -> tuple[keras.Model, str, tuple[str, ...], set[str]]:
    """model, the ONNX model kind, its inputs, and the layer names int8 keeps in float32."""
    if kind == "deepfusenet":
        model = build_deepfusenet(
            vgg_streams["visual"], vgg_streams["thermal"], build_fusion_head(len(CLASSES))
        )
        kept = {"visual_caffe_preprocess", "thermal_caffe_preprocess", "fusion_fc1", "predictions"}
        return model, "deepfusenet", ("visual", "thermal"), kept
    if kind == "finetune_vgg16":
        kept = {"visual_caffe_preprocess", "visual_predictions"}
        return vgg_streams["visual"], "finetune_visual", ("visual",), kept
    if kind == "finetune_resnet50":
        keras.utils.set_random_seed(1)
        kept = {"thermal_caffe_preprocess", "thermal_predictions"}
        return stream("resnet50", "thermal"), "finetune_thermal", ("thermal",), kept
    keras.utils.set_random_seed(2)
    encoders = [
        encoder_from_autoencoder(
            build_autoencoder(SAFE_SIZE, name, code_input_size=16, code_filters=8), name
        )
        for name in ("visual", "thermal")
    ]
    for encoder in encoders:
        spread_the_code(encoder)
    return (
        # the kit recipe's SAFE-CNN: standardised codes and the pooled skip its probe start uses
        build_safe_cnn(*encoders, len(CLASSES), code_norm=True, probe_skip=True),
        "safe_cnn",
        ("visual", "thermal"),
        {"predictions"},
    )


def spread_the_code(encoder: keras.Model, gain: float = 4.0) -> None:
    """Scale a random encoder's kernels so its sigmoid code spans the range as a trained one's.

    At Glorot initialisation the code is 0.5 +- 0.01 for every input (std over inputs 0.011);
    a head amplifying differences that small amplifies int8's rounding of the code (1/255) as
    much (62 % top-1 agreement). With gain 4 the code varies by ~0.1 between inputs.
    """
    stream = encoder.name.removesuffix("_encoder")
    for name in (f"{stream}_enc1", f"{stream}_code"):
        layer = saved_layer(encoder, name)
        kernel, bias = layer.get_weights()
        layer.set_weights([kernel * gain, bias])


def model_info(kind: str, names, size: int) -> ModelInfo:
    return ModelInfo(
        model_kind=kind,
        classes=CLASSES,
        vegetation_classes=("weed", "crop"),
        inputs=tuple(names),
        output="probabilities",
        image_size=size,
        thermal_normalisation=THERMAL_NORMALISATION,
        weights="none",
    )


def int8_weights(graph: onnx.GraphProto) -> dict[str, bool]:
    """Node name -> whether its weight (input 1) is an int8 initializer behind a DequantizeLinear;
    for every Conv / MatMul / Gemm node."""
    initializers = {init.name: init for init in graph.initializer}
    producer = {output: node for node in graph.node for output in node.output}
    found = {}
    for node in graph.node:
        if node.op_type not in MATRIX_OPS:
            continue
        source = producer.get(node.input[1])
        found[node.name] = (
            source is not None
            and source.op_type == "DequantizeLinear"
            and source.input[0] in initializers
            and initializers[source.input[0]].data_type == TensorProto.INT8
        )
    return found


def layer_names(model: keras.Model) -> list[str]:
    names = []
    for layer in model.layers:
        names.append(layer.name)
        if isinstance(layer, keras.Model):
            names.extend(layer_names(layer))
    return names


@pytest.mark.parametrize("kind", ["deepfusenet", "finetune_vgg16", "safe_cnn", "finetune_resnet50"])
def test_real_architecture_exports_with_parity_and_a_qdq_int8_copy(kind, vgg_streams, tmp_path):
    model, model_kind, names, kept = build(kind, vgg_streams)
    size = SAFE_SIZE if model_kind == "safe_cnn" else SIZE
    feeds = tinted_pairs(16, size, names, seed=3)
    spread_the_head(model, "predictions" if len(names) == 2 else f"{names[0]}_predictions", feeds)
    samples = exporter.Samples(
        feeds, None, "16 tinted pairs", tinted_pairs(16, size, names, seed=4), "16 tinted pairs"
    )
    options = exporter.ExportOptions(
        model=Path(f"{model_kind}.keras"),
        out=tmp_path / f"{model_kind}.onnx",
        min_agreement=MIN_AGREEMENT,
    )
    info = model_info(model_kind, names, size)

    fp32 = exporter.export_onnx_fp32(model, info, samples, options.out, options)
    expected = model.predict(keras_feed(feeds), verbose=0)
    assert np.ptp(expected, axis=0).max() > 0.3, expected  # distinct answers, not ~1/K each
    assert len(set(expected.argmax(axis=1))) >= 2
    got = run_session(load_session(fp32.temp), feeds)
    assert [i.name for i in load_session(fp32.temp).get_inputs()] == list(names)
    assert np.abs(got - expected).max() <= PARITY

    int8 = exporter.export_onnx_int8(fp32, info, samples, options)
    graph = onnx.load(str(int8.temp)).graph
    ops = {node.op_type for node in graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    weights = int8_weights(graph)
    known = layer_names(model)
    by_layer: dict[str, list[bool]] = {}
    for node, is_int8 in weights.items():
        by_layer.setdefault(layer_of_node(node, known), []).append(is_int8)
    assert kept <= set(by_layer), sorted(by_layer)  # the kept layers, by their real node names
    for layer, quantised in by_layer.items():
        assert not any(quantised) if layer in kept else all(quantised), (layer, quantised)
    assert sum(map(len, by_layer.values())) - len(kept) >= 4  # the convolutions are int8

    int8_probabilities = run_session(load_session(int8.temp), feeds)
    agreement = compare_probabilities(got, int8_probabilities)
    assert agreement.top1_agreement >= MIN_AGREEMENT, agreement.describe()
    assert agreement.mean_abs_diff < 0.05, agreement.describe()
    ranked = np.sort(got, axis=1)
    confident = ranked[:, -1] - ranked[:, -2] >= CONFIDENT
    assert confident.sum() >= 4, ranked
    winners = got.argmax(axis=1)[confident]
    assert (int8_probabilities.argmax(axis=1)[confident] == winners).all(), agreement.describe()
