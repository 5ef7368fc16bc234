"""int8 / fp16 copies and their comparison with float32, on a small hand-built conv ONNX model."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from deepfusenet.data.dataset import Pair
from deepfusenet.export import quantize as quantize_module
from deepfusenet.export.quantize import (
    INT8_SCHEMES,
    INT8_TARGETS,
    PairCalibrationReader,
    accuracy,
    batches,
    check_int8_scheme,
    compare_probabilities,
    convert_fp16,
    generated_feeds,
    int8_scheme_note,
    load_session,
    pair_feeds,
    pairs_per_second,
    quantize_int8,
    run_session,
    write_int8_scheme,
)
from deepfusenet.runtime import hardware
from deepfusenet.runtime.onnx_metadata import ModelInfo, read_metadata, write_metadata
from preprocessing.image_io import THERMAL_NORMALISATION, read_thermal

SIZE = 16
NAMES = ("visual", "thermal")


def conv_model(seed: int = 2) -> onnx.ModelProto:
    """NHWC raw pixels -> /255 -> 2 x (Conv 3x3 + Relu) per stream -> pooled -> Gemm -> softmax."""
    rng = np.random.default_rng(seed)
    nodes, initializers, pooled = [], [], []

    def const(name, array):
        initializers.append(numpy_helper.from_array(np.asarray(array, dtype=np.float32), name))
        return name

    for name in NAMES:
        nodes.append(helper.make_node("Transpose", [name], [f"{name}_nchw"], perm=[0, 3, 1, 2]))
        nodes.append(
            helper.make_node("Mul", [f"{name}_nchw", const(f"{name}_s", 1 / 255)], [f"{name}_x0"])
        )
        channels = 3
        for i in (1, 2):
            weight = rng.normal(0, 0.5, (8, channels, 3, 3))
            bias = rng.normal(0, 0.1, 8)
            inputs = [
                f"{name}_x{i - 1}",
                const(f"{name}_w{i}", weight),
                const(f"{name}_b{i}", bias),
            ]
            nodes.append(helper.make_node("Conv", inputs, [f"{name}_c{i}"], pads=[1, 1, 1, 1]))
            nodes.append(helper.make_node("Relu", [f"{name}_c{i}"], [f"{name}_x{i}"]))
            channels = 8
        nodes.append(helper.make_node("GlobalAveragePool", [f"{name}_x2"], [f"{name}_gap"]))
        nodes.append(helper.make_node("Flatten", [f"{name}_gap"], [f"{name}_features"]))
        pooled.append(f"{name}_features")
    nodes.append(helper.make_node("Concat", pooled, ["features"], axis=1))
    gemm = [const("fc_w", rng.normal(0, 3.0, (16, 4))), const("fc_b", np.zeros(4))]
    nodes.append(helper.make_node("Gemm", ["features", *gemm], ["logits"], name="predictions/Gemm"))
    nodes.append(helper.make_node("Softmax", ["logits"], ["probabilities"], axis=-1))
    shape = ["batch", SIZE, SIZE, 3]
    graph = helper.make_graph(
        nodes,
        "conv",
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, shape) for n in NAMES],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["batch", 4])],
        initializer=initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    write_metadata(
        model,
        ModelInfo(
            model_kind="deepfusenet",
            classes=("a", "b", "c", "d"),
            vegetation_classes=("a",),
            inputs=NAMES,
            output="probabilities",
            image_size=SIZE,
            thermal_normalisation=THERMAL_NORMALISATION,
            weights="none",
        ),
    )
    return model


@pytest.fixture
def fp32_path(tmp_path):
    path = tmp_path / "fp32.onnx"
    onnx.save(conv_model(), str(path))
    return path


def structured_feeds(n: int, seed: int) -> dict[str, np.ndarray]:
    """Smooth tinted images (a colour per image + blurred noise), so the classes vary."""
    rng = np.random.default_rng(seed)
    feeds = {}
    for name in NAMES:
        noise = rng.uniform(0, 255, (n, SIZE, SIZE, 3)).astype(np.float32)
        tint = rng.uniform(0, 255, (n, 1, 1, 3)).astype(np.float32)
        blurred = np.stack([cv2.GaussianBlur(image, (5, 5), 1.5) for image in noise])
        feeds[name] = 0.3 * blurred + 0.7 * tint
    return feeds


def test_compare_probabilities_known_values():
    reference = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4]])
    candidate = np.array([[0.8, 0.2], [0.2, 0.8], [0.4, 0.6]])
    result = compare_probabilities(reference, candidate)
    assert result.n == 3
    assert result.max_abs_diff == pytest.approx(0.2)
    assert result.mean_abs_diff == pytest.approx((0.1 + 0.1 + 0 + 0 + 0.2 + 0.2) / 6)
    assert result.top1_agreement == pytest.approx(2 / 3)
    assert "top-1 agreement 66.7% (2/3)" in result.describe()
    assert accuracy(reference, np.array([0, 1, 1])) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="cannot compare probabilities of shapes"):
        compare_probabilities(reference, candidate[:2])


def test_calibration_reader_yields_batches_and_rewinds():
    feeds = generated_feeds(5, SIZE, NAMES)
    reader = PairCalibrationReader(feeds, batch_size=2)
    sizes = []
    while (batch := reader.get_next()) is not None:
        assert set(batch) == set(NAMES)
        sizes.append(len(batch["visual"]))
    assert sizes == [2, 2, 1] and len(reader) == 3
    reader.rewind()
    np.testing.assert_array_equal(reader.get_next()["thermal"], feeds["thermal"][:2])
    with pytest.raises(ValueError, match="at least one pair"):
        PairCalibrationReader({"visual": np.zeros((0, SIZE, SIZE, 3))})
    assert [len(b["visual"]) for b in batches(feeds, 4)] == [4, 1]


def test_int8_is_static_qdq_per_channel_and_agrees(tmp_path, fp32_path):
    # the default (portable, 7-bit) scheme: measured 96.9 % (62/64), mean |diff| 0.0101 on an AVX2
    # EPYC without VNNI, where full-range weights (vnni) saturate: 95.3 %, mean |diff| 0.0219
    out = tmp_path / "int8.onnx"
    quantize_int8(fp32_path, out, structured_feeds(16, seed=1))
    model = onnx.load(str(out))
    ops = [node.op_type for node in model.graph.node]
    assert "QuantizeLinear" in ops and "DequantizeLinear" in ops
    initializers = {init.name: init for init in model.graph.initializer}
    weight_scales = [
        numpy_helper.to_array(initializers[node.input[1]])
        for node in model.graph.node
        if node.op_type == "DequantizeLinear"
        and initializers.get(node.input[0]) is not None
        and initializers[node.input[0]].data_type == TensorProto.INT8
        and len(initializers[node.input[0]].dims) == 4
    ]
    assert weight_scales and all(scale.shape == (8,) for scale in weight_scales)  # per channel
    assert read_metadata(out).classes == ("a", "b", "c", "d")
    head = next(node for node in model.graph.node if node.op_type == "Gemm")
    assert head.input[1] == "fc_w" and initializers["fc_w"].data_type == TensorProto.FLOAT  # kept
    test = structured_feeds(64, seed=2)
    reference = run_session(load_session(fp32_path), test)
    candidate = run_session(load_session(out), test)
    assert len(set(reference.argmax(axis=1))) >= 2  # not a model that always says one class
    result = compare_probabilities(reference, candidate)
    assert result.top1_agreement >= 0.95, result.describe()
    assert result.mean_abs_diff < 0.02, result.describe()


def _int8_conv_weights(path) -> list[np.ndarray]:
    model = onnx.load(str(path))
    return [
        numpy_helper.to_array(init)
        for init in model.graph.initializer
        if init.data_type == TensorProto.INT8 and len(init.dims) == 4
    ]


@pytest.mark.parametrize(("scheme", "largest"), [("portable", 64), ("vnni", 127)])
def test_the_int8_scheme_sets_the_weights_range(tmp_path, fp32_path, scheme, largest):
    # portable = reduce_range: 7-bit weights (symmetric, |w| <= 64), which u8 x s8 kernels without
    # VNNI add in 16 bits without saturating; vnni = the full int8 range (127 on the widest channel)
    out = tmp_path / f"{scheme}.onnx"
    quantize_int8(fp32_path, out, structured_feeds(16, seed=1), scheme=scheme)
    weights = _int8_conv_weights(out)
    assert weights and max(int(np.abs(w).max()) for w in weights) == largest


def test_an_unknown_int8_scheme_is_refused_naming_the_choices(tmp_path, fp32_path):
    with pytest.raises(ValueError, match=r"scheme=\.\.\.\) must be one of portable, vnni, got 'x'"):
        quantize_int8(fp32_path, tmp_path / "x.onnx", structured_feeds(2, seed=1), scheme="x")
    assert check_int8_scheme("vnni") == "vnni"
    with pytest.raises(ValueError, match="--int8-scheme must be one of portable, vnni"):
        check_int8_scheme("int7")


AVX2_CPU = "model name\t: Test EPYC\nflags\t\t: fpu sse2 avx2 fma\n"
VNNI_CPU = "model name\t: Test Xeon\nflags\t\t: fpu avx2 fma avx512f avx512_vnni\n"


def fake_cpu(tmp_path, text: str):
    path = tmp_path / "cpuinfo"
    path.write_text(text)
    return hardware.read_cpu(path)


def test_the_scheme_note_says_where_the_measured_agreement_holds(tmp_path):
    avx2, vnni = fake_cpu(tmp_path, AVX2_CPU), fake_cpu(tmp_path, VNNI_CPU)
    portable = int8_scheme_note("portable", avx2)
    assert avx2.line() in portable and "holds on any of them" in portable
    assert "the runtime re-checks" in portable
    saturating = int8_scheme_note("vnni", avx2)
    assert f"measured on this CPU: {avx2.line()}" in saturating
    assert "lacks VNNI/AMX (missing: avx512_vnni, avx_vnni, amx_int8)" in saturating
    assert "does not hold for the VNNI target either way" in saturating
    assert "use --int8-scheme portable" in saturating
    on_target = int8_scheme_note("vnni", vnni)
    assert vnni.line() in on_target and "int8 dot products: avx512_vnni" in on_target
    assert "lacks" not in on_target and INT8_TARGETS["vnni"] in on_target


@pytest.mark.parametrize("scheme", INT8_SCHEMES)
def test_the_int8_scheme_keys_are_written_beside_the_metadata(tmp_path, fp32_path, scheme):
    cpu = fake_cpu(tmp_path, AVX2_CPU)
    proto = onnx.load(str(fp32_path))
    write_int8_scheme(proto, scheme, cpu)
    write_int8_scheme(proto, scheme, cpu)  # rewriting replaces, never duplicates
    props = [(p.key, p.value) for p in proto.metadata_props]
    ours = {key: value for key, value in props if key.startswith("deepfusenet.int8_")}
    assert len(ours) == 3 == len([k for k, _ in props if k.startswith("deepfusenet.int8_")])
    assert ours["deepfusenet.int8_scheme"] == scheme
    assert (
        ours["deepfusenet.int8_targets"]
        == {
            "portable": "any x86-64 CPU (7-bit weights)",
            "vnni": "x86-64 CPUs with VNNI or AMX (avx512_vnni, avx_vnni or amx_int8)",
        }[scheme]
    )
    assert ours["deepfusenet.int8_checked_on"] == cpu.line()
    assert read_metadata(proto).classes == ("a", "b", "c", "d")  # the rest still reads


def test_fp16_keeps_float32_inputs_and_agrees(tmp_path, fp32_path):
    converted = convert_fp16(onnx.load(str(fp32_path)))
    assert converted.graph.input[0].type.tensor_type.elem_type == TensorProto.FLOAT
    assert {init.data_type for init in converted.graph.initializer} == {TensorProto.FLOAT16}
    onnx.save(converted, str(tmp_path / "fp16.onnx"))
    feeds = structured_feeds(16, seed=3)
    result = compare_probabilities(
        run_session(load_session(fp32_path), feeds),
        run_session(load_session(tmp_path / "fp16.onnx"), feeds),
    )
    assert result.top1_agreement == 1.0 and result.max_abs_diff < 1e-2
    assert read_metadata(tmp_path / "fp16.onnx").inputs == NAMES


def test_pairs_per_second_is_positive(fp32_path):
    speed = pairs_per_second(
        load_session(fp32_path, threads=1),
        generated_feeds(3, SIZE, NAMES),
        batch_size=4,
        min_seconds=0.05,
    )
    assert speed > 0


class ClockedSession:
    """Stands in for an onnxruntime session: call ``i`` takes ``durations[i]`` seconds on a fake
    clock, and the batch shapes it was given are recorded."""

    def __init__(self, durations):
        self.durations = list(durations)
        self.now = 0.0
        self.shapes = []

    def perf_counter(self) -> float:
        return self.now

    def get_outputs(self):
        return [SimpleNamespace(name="probabilities")]

    def run(self, names, feeds):
        assert names == ["probabilities"]
        self.shapes.append({name: array.shape for name, array in feeds.items()})
        self.now += self.durations.pop(0)
        return [np.zeros((len(feeds["visual"]), 4), np.float32)]


def test_pairs_per_second_is_the_batch_over_the_median_timed_call(monkeypatch):
    # warm-up 5 s (not timed), then 0.1, 0.6, 0.2, 0.2 s: 1.1 s >= min_seconds after 4 calls.
    session = ClockedSession([5.0, 0.1, 0.6, 0.2, 0.2, 99.0])
    monkeypatch.setattr(quantize_module, "time", session)
    speed = pairs_per_second(
        session, generated_feeds(3, SIZE, NAMES), batch_size=4, min_seconds=1.0, min_repeats=3
    )
    assert speed == pytest.approx(4 / 0.2)  # median 0.2 s; the mean (0.275 s) would give 14.5
    assert len(session.shapes) == 5  # warm-up + 4 timed calls, then it stopped
    assert all(shapes == {name: (4, SIZE, SIZE, 3) for name in NAMES} for shapes in session.shapes)


def test_pair_feeds_read_frames_as_the_runtime_does(tmp_path):
    visual = np.zeros((2 * SIZE, 2 * SIZE, 3), dtype=np.uint8)
    visual[..., 0] = 200  # RGB red; stored as BGR on disk
    cv2.imwrite(str(tmp_path / "v.png"), visual[:, :, ::-1])
    thermal16 = np.tile(np.linspace(0, 65535, 2 * SIZE, dtype=np.uint16), (2 * SIZE, 1))
    cv2.imwrite(str(tmp_path / "t.png"), thermal16)
    pairs = [Pair(tmp_path / "v.png", tmp_path / "t.png", 3, "d")]
    feeds, labels = pair_feeds(pairs, SIZE, NAMES)
    assert feeds["visual"].shape == (1, SIZE, SIZE, 3) and labels.tolist() == [3]
    np.testing.assert_allclose(feeds["visual"][0, ..., 0], 200)
    np.testing.assert_allclose(feeds["visual"][0, ..., 1:], 0)
    thermal = feeds["thermal"][0]
    np.testing.assert_array_equal(thermal[..., 0], thermal[..., 2])  # grey on 3 channels
    stretched = read_thermal(tmp_path / "t.png")  # 16-bit: percentile stretch to 0..255
    assert stretched.min() == 0.0 and stretched.max() == 255.0
    expected = cv2.resize(stretched, (SIZE, SIZE), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(thermal[..., 1], expected, rtol=1e-6)


def test_the_int8_qdq_copy_runs_in_int8_on_openvino_and_agrees_with_onnxruntime_int8(
    tmp_path, fp32_path
):
    pytest.importorskip("openvino")
    from deepfusenet.runtime import engines

    out = tmp_path / "int8.onnx"
    quantize_int8(fp32_path, out, structured_feeds(16, seed=1))
    proto = onnx.load(str(out))
    write_metadata(proto, replace(read_metadata(proto), precision="int8-qdq"))  # as export.py
    onnx.save(proto, str(out))
    reference, ort_report = engines.open_engine(out)
    openvino, report = engines.open_engine(
        out, engine="openvino", precision="fp32", cache_dir=tmp_path / "cache"
    )
    assert (ort_report.engine_precision, report.engine_precision) == ("int8", "int8")
    test = structured_feeds(64, seed=2)
    expected = run_session(load_session(out), test)
    (candidate,) = openvino.run(None, test)[:1]  # the first run is checked (no stored pairs)
    assert "vs onnxruntime int8 on the first input" in report.parity and report.fallback is None
    result = compare_probabilities(expected, candidate)
    assert result.top1_agreement >= 0.95, result.describe()
