"""Segmenter export: dynamic frame size with parity on full frames, metadata, int8 pixel criteria."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

from deepfusenet.export import exporter, segmenter_export
from deepfusenet.export.exporter import CopyRefused, ExportOptions, VerificationError
from deepfusenet.export.segmenter_export import MAX_IOU_DROP, int8_decision
from deepfusenet.runtime.onnx_metadata import read_metadata

RUN = {
    "classes": ["soil", "vegetation"],
    "vegetation_classes": ["vegetation"],
    "image_size": 32,
    "weights": "none",
    "backbone": "vgg16",
}


@pytest.fixture(scope="module")
def tiny_segmenter(tmp_path_factory):
    from deepfusenet.models.model_io import save_model
    from deepfusenet.models.segmenter import build_segmenter

    folder = tmp_path_factory.mktemp("run")
    model = build_segmenter(weights="none", encoder_blocks=2, decoder_widths=(4, 8))
    return save_model(model, folder / "segmenter.keras")


def _run_json(folder, **extra):
    (folder / "run.json").write_text(json.dumps({**RUN, **extra}))


def test_export_has_dynamic_frames_parity_at_two_sizes_and_metadata(
    tiny_segmenter, tmp_path, monkeypatch, capsys
):
    import onnx
    import onnxruntime

    _run_json(tiny_segmenter.parent, segment_threshold=0.35, segment_modality_dropout=0.2)
    out = tmp_path / "segmenter.onnx"
    written = exporter.run_export(ExportOptions(model=tiny_segmenter, out=out))
    assert written == [out]
    printed = capsys.readouterr().out
    assert "83x61, 130x75" in printed  # the two generated frame sizes
    diff = float(printed.split("max |diff| ")[1].split()[0])
    assert diff <= 1e-4
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    graph = onnx.load(str(out)).graph
    for value in [*graph.input, *graph.output]:
        names = [d.dim_param for d in value.type.tensor_type.shape.dim[:3]]
        assert names == ["batch", "height", "width"]
    frame = np.full((2, 37, 45, 3), 100.0, np.float32)
    (probability,) = session.run(None, {"visual": frame, "thermal": frame})
    assert probability.shape == (2, 37, 45, 1)
    info = read_metadata(out)
    assert (info.model_kind, info.dense_output, info.threshold) == (
        "segmenter",
        "vegetation_probability",
        0.35,
    )
    assert info.modality_dropout == 0.2 and info.is_dense
    assert info.missing_stream_pixel == pytest.approx((123.68, 116.779, 103.939))


def test_export_stores_two_frames_and_their_fp32_outputs_for_the_runtimes_engine_check(
    tiny_segmenter, tmp_path, capsys
):
    import onnxruntime

    from deepfusenet.runtime import engines, parity_pairs

    _run_json(tiny_segmenter.parent, segment_threshold=0.35)
    out = tmp_path / "segmenter.onnx"
    exporter.run_export(ExportOptions(model=tiny_segmenter, out=out))
    assert "stored 2 of the generated frames" in capsys.readouterr().out
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    pairs = parity_pairs.stored_pairs(session.get_modelmeta().custom_metadata_map)
    assert [f["visual"].shape for f in pairs.feeds] == [(1, 61, 83, 3), (1, 75, 130, 3)]
    for feeds, expected in zip(pairs.feeds, pairs.outputs, strict=True):
        np.testing.assert_allclose(session.run(None, feeds)[0], expected, atol=1e-6)
    assert read_metadata(out).threshold == pytest.approx(0.35)  # the metadata is untouched
    if engines.openvino_installed():
        report = engines.open_engine(out, engine="openvino", precision="fp32",
                                     cache_dir=tmp_path / "cache")[1]  # fmt: skip
        assert "stored pairs (2 of the generated frames" in report.parity


def test_export_refuses_a_run_without_a_threshold(tiny_segmenter, tmp_path, monkeypatch):
    _run_json(tiny_segmenter.parent)
    out = tmp_path / "segmenter.onnx"
    with pytest.raises(ValueError, match="no 'segment_threshold'.*segment stage"):
        exporter.run_export(ExportOptions(model=tiny_segmenter, out=out))
    assert not list(tmp_path.iterdir())


def test_int8_without_the_runs_scenes_is_refused_and_the_fp32_file_kept(
    tiny_segmenter, tmp_path, monkeypatch
):
    _run_json(tiny_segmenter.parent, segment_threshold=0.5)
    out = tmp_path / "segmenter.onnx"
    with pytest.raises(CopyRefused, match="int8 needs training crops.*float32 file is still"):
        exporter.run_export(ExportOptions(model=tiny_segmenter, out=out, quantize="int8"))
    assert [p.name for p in tmp_path.iterdir()] == ["segmenter.onnx"]
    assert read_metadata(out).precision == "fp32"


AVX2_CPU = "model name\t: Fake EPYC\nflags\t\t: fpu sse2 avx2 fma\n"


@pytest.mark.parametrize("accepted", [True, False], ids=["accepted", "refused"])
def test_the_segmenter_int8_gate_names_the_cpu_and_keeps_fp32_when_refused(
    tiny_segmenter, tmp_path, monkeypatch, capsys, accepted
):
    # generated frames with masks and crops, a faked CPU and a faked verdict: the gate's decision
    # and message are tested, not this machine's int8 kernels
    from deepfusenet.runtime import hardware

    _run_json(tiny_segmenter.parent, segment_threshold=0.5)
    (tmp_path / "cpuinfo").write_text(AVX2_CPU)
    monkeypatch.setenv(hardware.CPUINFO_ENV, str(tmp_path / "cpuinfo"))
    rng = np.random.default_rng(0)
    frames = [{n: rng.uniform(0, 255, (1, 40, 48, 3)).astype(np.float32)
               for n in ("visual", "thermal")}]  # fmt: skip
    crops = {
        n: rng.uniform(0, 255, (4, 32, 32, 3)).astype(np.float32) for n in ("visual", "thermal")
    }
    samples = segmenter_export.SegmentSamples(
        frames, [rng.random((40, 48)) > 0.5], "1 test frame", crops, "4 crops"
    )
    monkeypatch.setattr(segmenter_export, "collect_segment_samples", lambda *a, **k: samples)
    verdict = segmenter_export.Int8Decision(1920, 0.9, 0.5, 0.4, accepted, "" if accepted else "x")
    monkeypatch.setattr(segmenter_export, "int8_decision", lambda *a, **k: verdict)
    out = tmp_path / "out" / "segmenter.onnx"
    out.parent.mkdir()
    options = ExportOptions(model=tiny_segmenter, out=out, quantize="int8", int8_scheme="vnni")
    line = hardware.read_cpu().line()
    if accepted:
        assert exporter.run_export(options) == [out, out.with_suffix(".int8.onnx")]
        props = {
            p.key: p.value for p in onnx.load(str(out.with_suffix(".int8.onnx"))).metadata_props
        }
        assert props["deepfusenet.int8_scheme"] == "vnni"
        assert props["deepfusenet.int8_checked_on"] == line
        assert read_metadata(out.with_suffix(".int8.onnx")).precision == "int8-qdq"
    else:
        with pytest.raises(CopyRefused) as refused:
            exporter.run_export(options)
        message = str(refused.value)
        assert message.startswith("int8 segmenter refused (x; int8 scheme vnni") and line in message
        assert "lacks VNNI/AMX (missing: avx512_vnni, avx_vnni, amx_int8)" in message
        assert f"the verified float32 file is still written ({out})" in message
        assert "--int8-scheme portable" in message
        assert [p.name for p in out.parent.iterdir()] == ["segmenter.onnx"]
    assert f"measured on this CPU: {line}" in capsys.readouterr().out
    assert read_metadata(out).precision == "fp32"


def test_parity_beyond_tolerance_keeps_nothing(tiny_segmenter, tmp_path, monkeypatch):
    _run_json(tiny_segmenter.parent, segment_threshold=0.5)
    out = tmp_path / "segmenter.onnx"
    with pytest.raises(VerificationError, match="differs from Keras"):
        # a tolerance below float32 round-off (tolerances <= 0 are refused as bad input)
        exporter.run_export(ExportOptions(model=tiny_segmenter, out=out, tolerance=1e-12))
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------- int8 accept / refuse logic
def _frames(values):
    return [np.asarray(values, np.float32).reshape(10, 100)]


def test_int8_is_kept_when_labels_and_iou_hold():
    fp32 = _frames(np.linspace(0, 1, 1000))
    truth = [fp32[0] > 0.5]
    int8 = [fp32[0] + 0.001]  # moves 1 pixel of 1000 across 0.5: 99.9 % keep their label
    decision = int8_decision(fp32, int8, truth, 0.5)
    assert decision.accepted and decision.label_agreement == pytest.approx(0.999)
    assert decision.iou_fp32 == 1.0 and decision.iou_drop_points < 100 * MAX_IOU_DROP
    assert "99.900% of 1000 test pixels keep their label" in decision.describe()


def test_int8_is_refused_below_the_label_agreement():
    fp32 = _frames(np.linspace(0, 1, 1000))
    int8 = [fp32[0] + 0.006]  # 6 pixels flip: 99.4 % < 99.5 %
    decision = int8_decision(fp32, int8, [fp32[0] > 0.5], 0.5)
    assert not decision.accepted and "label agreement 99.400%" in decision.reason


def test_int8_is_refused_when_iou_drops_more_than_half_a_point():
    fp32 = _frames(np.linspace(0, 1, 1000))
    truth = [fp32[0] > 0.99]  # 10 vegetation pixels: one lost pixel costs 10 points
    int8 = [fp32[0] - 0.003]  # 3 of them fall below the threshold: 99.7 % keep their label
    decision = int8_decision(fp32, int8, truth, 0.99)
    assert decision.label_agreement == pytest.approx(0.997)
    assert decision.iou_drop_points == pytest.approx(30.0)
    assert not decision.accepted and "IoU drop 30.00 > 0.5 points" in decision.reason


def test_int8_without_masks_is_refused_and_shapes_are_checked():
    fp32 = _frames(np.linspace(0, 1, 1000))
    assert not int8_decision(fp32, fp32, None, 0.5).accepted
    with pytest.raises(ValueError, match="shapes differ"):
        int8_decision(fp32, [np.zeros((3, 3))], None, 0.5)
    with pytest.raises(ValueError, match="same non-empty"):
        int8_decision([], [], None, 0.5)


def test_generated_frames_are_two_sizes_not_multiples_of_the_stride(tmp_path):
    options = ExportOptions(model=tmp_path / "m.keras", out=tmp_path / "m.onnx")
    samples = segmenter_export.collect_segment_samples(None, None, options, crop=32)
    shapes = {frame["visual"].shape[1:3] for frame in samples.frames}
    assert len(shapes) == 2 and all(h % 2 or w % 2 for h, w in shapes)
    assert samples.calibration is None and samples.truths is None


@pytest.fixture(scope="module")
def compact_segmenter(tmp_path_factory):
    import keras

    from deepfusenet.models.compact_segmenter import build_compact_segmenter
    from deepfusenet.models.model_io import save_model

    keras.utils.set_random_seed(0)
    model = build_compact_segmenter(widths=(4, 8, 16))
    # batch-norm statistics away from their initial values, so parity covers their folding
    model.compile(optimizer="adam", loss="binary_crossentropy")
    rng = np.random.default_rng(0)
    x = {s: rng.uniform(0, 255, (4, 16, 16, 3)).astype(np.float32) for s in ("visual", "thermal")}
    model.fit(x, np.ones((4, 16, 16, 1), np.float32), epochs=2, verbose=0)
    folder = tmp_path_factory.mktemp("compact_run")
    return save_model(model, folder / "segmenter.keras")


def test_a_compact_segmenter_exports_with_parity_and_names_its_architecture(
    compact_segmenter, tiny_segmenter, tmp_path, capsys
):
    import onnxruntime

    # the run's patch stages started from ImageNet; the compact segmenter did not
    _run_json(compact_segmenter.parent, segment_threshold=0.4, segment_arch="compact",
              weights="imagenet")  # fmt: skip
    out = tmp_path / "compact.onnx"
    assert exporter.run_export(ExportOptions(model=compact_segmenter, out=out)) == [out]
    diff = float(capsys.readouterr().out.split("max |diff| ")[1].split()[0])
    assert diff <= 1e-4
    info = read_metadata(out)
    assert (info.segmenter_arch, info.weights, info.threshold) == ("compact", "none", 0.4)
    props = onnx.load(str(out)).metadata_props
    assert {p.key: p.value for p in props}["deepfusenet.segmenter_arch"] == "compact"
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    frame = np.full((1, 29, 43, 3), 90.0, np.float32)
    assert session.run(None, {"visual": frame, "thermal": frame})[0].shape == (1, 29, 43, 1)
    # a run.json from before the option: its segmenter is the VGG16 one
    _run_json(tiny_segmenter.parent, segment_threshold=0.35)
    old = tmp_path / "vgg16.onnx"
    exporter.run_export(ExportOptions(model=tiny_segmenter, out=old))
    assert read_metadata(old).segmenter_arch == "vgg16"


def test_the_runtimes_dense_path_runs_a_compact_export(compact_segmenter, tmp_path, capsys):
    import cv2

    from deepfusenet.runtime import vegetation_runtime

    _run_json(compact_segmenter.parent, segment_threshold=0.4, segment_arch="compact")
    model = tmp_path / "compact.onnx"
    exporter.run_export(ExportOptions(model=compact_segmenter, out=model))
    rng = np.random.default_rng(1)
    cv2.imwrite(str(tmp_path / "f.png"), rng.integers(0, 256, (37, 53, 3), dtype=np.uint8))
    (tmp_path / "ir").mkdir()
    cv2.imwrite(str(tmp_path / "ir" / "f.png"), rng.integers(0, 256, (37, 53), dtype=np.uint8))
    out = tmp_path / "out"
    args = ["--model", str(model), "--visual", str(tmp_path / "f.png"), "--out", str(out)]
    capsys.readouterr()
    assert vegetation_runtime.main([*args, "--thermal", str(tmp_path / "ir" / "f.png")]) == 0
    assert "f: 1 pass" in capsys.readouterr().out
    mask = cv2.imread(str(out / "f_mask.png"), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (37, 53)
    # a camera down: the fill pixel of the metadata, as for the VGG16 segmenter
    assert vegetation_runtime.main(args) == 0
    assert "thermal missing: fed the training fill pixel" in capsys.readouterr().out
