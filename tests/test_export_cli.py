"""`python export.py` end to end on a tiny run folder (32 px model, 8-pair dataset)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import cv2  # noqa: E402
import keras  # noqa: E402
import numpy as np  # noqa: E402
import onnx  # noqa: E402
import pytest  # noqa: E402
import tensorflow as tf  # noqa: E402
from keras import layers  # noqa: E402

import export  # noqa: E402
from deepfusenet.data.dataset import discover  # noqa: E402
from deepfusenet.export import exporter, onnx_export, quantize  # noqa: E402
from deepfusenet.models.model_io import save_model  # noqa: E402
from deepfusenet.runtime import hardware  # noqa: E402
from deepfusenet.runtime.onnx_metadata import read_metadata  # noqa: E402
from deepfusenet.runtime.vegetation_runtime import VegetationRuntime  # noqa: E402
from preprocessing.image_io import THERMAL_NORMALISATION  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SIZE = 32
CLASSES = ["non_vegetation", "vegetation"]


def tiny_fusion_model(seed: int = 0) -> keras.Model:
    """Two raw-pixel inputs -> per-stream conv -> concatenated -> softmax over 2 classes."""
    keras.utils.set_random_seed(seed)
    inputs = {name: keras.Input((SIZE, SIZE, 3), name=name) for name in ("visual", "thermal")}
    features = []
    for name, tensor in inputs.items():
        x = layers.Rescaling(1.0 / 255.0, name=f"{name}_scale")(tensor)
        x = layers.Conv2D(4, 3, strides=2, activation="relu", name=f"{name}_conv")(x)
        features.append(layers.GlobalAveragePooling2D(name=f"{name}_gap")(x))
    x = layers.Concatenate(name="fusion_concat")(features)
    outputs = layers.Dense(len(CLASSES), activation="softmax", name="predictions")(x)
    return keras.Model(inputs, outputs, name="deepfusenet")


def write_dataset(root: Path) -> Path:
    """plants18 layout: 2 pairs per class and split; vegetation greener, non-vegetation grey."""
    rng = np.random.default_rng(0)
    for split in ("train", "test"):
        for label, name in enumerate(CLASSES):
            for tree in ("images", "IRimages"):
                (root / tree / split / name).mkdir(parents=True)
            for i in range(2):
                visual = rng.integers(60, 120, (SIZE, SIZE, 3), dtype=np.uint8)
                visual[..., 1] += np.uint8(100 * label)
                cv2.imwrite(str(root / "images" / split / name / f"p{i}.png"), visual)
                thermal = rng.integers(0, 255, (SIZE, SIZE), dtype=np.uint8)
                cv2.imwrite(str(root / "IRimages" / split / name / f"p{i}.png"), thermal)
    return root


def write_run(folder: Path, model: keras.Model, data: Path | None, name="deepfusenet") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    run = {
        "classes": CLASSES,
        "vegetation_classes": ["vegetation"],
        "image_size": SIZE,
        "backbone": "vgg16",
        "weights": "none",
        "thermal_normalisation": THERMAL_NORMALISATION,
        "data": str(data) if data else None,
        "data_fingerprint": "test",
        "precision": "fp32",
    }
    (folder / "run.json").write_text(json.dumps(run))
    return save_model(model, folder / f"{name}.keras")


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("export")
    data = write_dataset(base / "plants18")
    return write_run(base / "run", tiny_fusion_model(), data).parent


def export_args(model: Path, out: Path, *extra: str) -> list[str]:
    return ["--model", str(model), "--out", str(out), "--verify-pairs", "4", *extra]


def test_export_verifies_on_test_pairs_and_writes_metadata(run_folder, tmp_path, capsys):
    out = tmp_path / "deepfusenet.onnx"
    assert export.main(export_args(run_folder / "deepfusenet.keras", out)) == 0
    printed = capsys.readouterr().out
    assert (
        "fp32 ONNX vs Keras on 4 test pairs of" in printed and "top-1 agreement 100.0%" in printed
    )
    assert "fp32 accuracy on the test split" in printed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deepfusenet.onnx"]  # no temp left
    info = read_metadata(out)
    assert info.classes == tuple(CLASSES) and info.vegetation_classes == ("vegetation",)
    assert info.inputs == ("visual", "thermal") and info.image_size == SIZE
    assert info.versions["tf2onnx"] and info.versions["keras"] == keras.__version__
    assert info.extra["source_model"] == "deepfusenet.keras" and info.extra["opset"] == "17"
    model = onnx.load(str(out))
    assert next(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) == 17
    # the runtime (TensorFlow-free) reproduces Keras on a pair
    feeds = quantize.generated_feeds(2, SIZE, ("visual", "thermal"), seed=9)
    keras_probs = tiny_fusion_model().predict(feeds, verbose=0)
    runtime_probs = VegetationRuntime(out).predict_pair(feeds["visual"], feeds["thermal"])
    np.testing.assert_allclose(runtime_probs, keras_probs, atol=1e-5)


def test_label_region_of_the_run_reaches_the_onnx_metadata(tmp_path, capsys):
    model = write_run(tmp_path / "run", tiny_fusion_model(seed=2), None)
    run_json = tmp_path / "run" / "run.json"
    run_json.write_text(json.dumps({**json.loads(run_json.read_text()), "label_region": 12}))
    out = tmp_path / "centre.onnx"
    assert export.main(export_args(model, out)) == 0
    assert read_metadata(out).label_region == 12
    assert read_metadata(out).extra["data_fingerprint"] == "test"


def test_without_a_dataset_generated_pairs_are_used(tmp_path, capsys):
    model = write_run(tmp_path / "run", tiny_fusion_model(seed=1), None)
    assert export.main(export_args(model, tmp_path / "g.onnx")) == 0
    assert "on 4 generated pairs (run.json names no dataset)" in capsys.readouterr().out


def test_int8_reports_agreement_and_accuracy(run_folder, tmp_path, capsys):
    out = tmp_path / "m.onnx"
    argv = export_args(run_folder / "deepfusenet.keras", out, "--quantize", "int8")
    # the default --min-agreement (99 %): int8 must agree on every one of the 4 test pairs
    assert export.main([*argv, "--calibration-pairs", "4"]) == 0
    printed = capsys.readouterr().out
    assert "int8 (portable scheme): calibrating on 4 train pairs of" in printed
    line = next(line for line in printed.splitlines() if "int8 ONNX vs fp32 ONNX" in line)
    assert "on 4 test pairs" in line and "top-1 agreement 100.0% (4/4)" in line, line
    numbers = re.search(r"max \|diff\| ([\d.e+-]+), mean \|diff\| ([\d.e+-]+)", line)
    assert float(numbers[1]) < 0.01 and float(numbers[2]) < 0.005, line  # measured 0.0014, 0.0009
    accuracies = re.search(r"test accuracy int8 ([\d.]+)%, fp32 ([\d.]+)%", line)
    assert accuracies[1] == accuracies[2], line  # same answers, so the same accuracy
    int8 = tmp_path / "m.int8.onnx"
    assert read_metadata(int8).precision == "int8-qdq"
    assert read_metadata(int8).extra["top1_agreement_with_fp32"].startswith("1.0000 on 4 test")
    assert read_metadata(out).precision == "fp32"
    props = quantize.load_session(int8).get_modelmeta().custom_metadata_map
    assert props["deepfusenet.int8_scheme"] == "portable"  # the default; engines.py reads this key
    assert props["deepfusenet.int8_targets"] == "any x86-64 CPU (7-bit weights)"
    assert props["deepfusenet.int8_checked_on"] == hardware.read_cpu().line()
    assert f"measured on this CPU: {hardware.read_cpu().line()}" in printed
    assert "this agreement holds on any of them" in printed
    assert (
        "deepfusenet.int8_scheme"
        not in quantize.load_session(out).get_modelmeta().custom_metadata_map
    )
    ops = {node.op_type for node in onnx.load(str(int8)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    # the files themselves, run here on the dataset's test pairs, agree as the export said
    test_pairs = discover(run_folder.parent / "plants18").splits["test"]
    feeds, _ = quantize.pair_feeds(test_pairs, SIZE, ("visual", "thermal"))
    fp32_probs = quantize.run_session(quantize.load_session(out), feeds)
    int8_probs = quantize.run_session(quantize.load_session(int8), feeds)
    agreement = quantize.compare_probabilities(fp32_probs, int8_probs)
    assert agreement.top1_agreement == 1.0 and agreement.max_abs_diff < 0.01, agreement.describe()


def _negated_copy(source: Path, target: Path) -> None:
    """A 'quantised' model that is wrong: the last Dense layer's weights negated."""
    model = onnx.load(str(source))
    for init in model.graph.initializer:
        if "predictions" in init.name and len(init.dims) == 2:
            array = -onnx.numpy_helper.to_array(init)
            init.CopyFrom(onnx.numpy_helper.from_array(array, init.name))
    onnx.save(model, str(target))


def _copy(source: Path, target: Path) -> None:
    """A 'quantised' model that agrees with float32 on every pair: the float32 file itself."""
    onnx.save(onnx.load(str(source)), str(target))


def test_int8_below_min_agreement_keeps_the_fp32_file(run_folder, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(
        quantize, "quantize_int8", lambda src, dst, calib, **kw: _negated_copy(src, dst)
    )
    out = tmp_path / "m.onnx"
    argv = export_args(run_folder / "deepfusenet.keras", out, "--quantize", "int8")
    assert export.main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("export.py: refused: int8 export agrees with float32 on"), err
    assert "below --min-agreement 99.0%" in err
    assert f"the verified float32 file is still written ({out})" in err
    for remedy in ("--calibration-pairs", "lower --min-agreement", "deploy the float32 file"):
        assert remedy in err, err
    # portable was in use: the hint names the model's own error, not the scheme, as the cause
    assert "7-bit weights saturate on no CPU" in err and "use --int8-scheme" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx"]  # no int8, no temp
    assert read_metadata(out).precision == "fp32"


AVX2_CPU = "model name\t: Fake EPYC\nflags\t\t: fpu sse2 avx2 fma\n"
VNNI_CPU = "model name\t: Fake Xeon\nflags\t\t: fpu avx2 fma avx512f avx512_vnni amx_int8\n"


@pytest.mark.parametrize("cpu", [AVX2_CPU, VNNI_CPU], ids=["avx2", "vnni"])
@pytest.mark.parametrize("agrees", [True, False], ids=["accepted", "refused"])
def test_the_vnni_gate_decides_on_the_measured_agreement_and_names_the_cpu(
    run_folder, tmp_path, monkeypatch, capsys, cpu, agrees
):
    # the CPU and the int8 copy's agreement are both faked: the gate's decision and message are
    # tested, not whether this machine's kernels saturate
    (tmp_path / "cpuinfo").write_text(cpu)
    monkeypatch.setenv(hardware.CPUINFO_ENV, str(tmp_path / "cpuinfo"))
    fake = hardware.read_cpu()
    schemes = []

    def fake_quantize(src, dst, calib, *, scheme, **kw):
        schemes.append(scheme)
        (_copy if agrees else _negated_copy)(src, dst)

    monkeypatch.setattr(quantize, "quantize_int8", fake_quantize)
    out = tmp_path / "out" / "m.onnx"
    out.parent.mkdir()
    argv = export_args(run_folder / "deepfusenet.keras", out, "--quantize", "int8")
    assert export.main([*argv, "--int8-scheme", "vnni"]) == (0 if agrees else 1)
    assert schemes == ["vnni"]
    captured = capsys.readouterr()
    assert "int8 (vnni scheme): calibrating" in captured.out
    assert f"measured on this CPU: {fake.line()}" in captured.out
    lacks = "this CPU lacks VNNI/AMX (missing: avx512_vnni, avx_vnni, amx_int8)"
    assert (lacks in captured.out) == (cpu == AVX2_CPU)
    int8 = out.with_suffix(".int8.onnx")
    assert read_metadata(out).precision == "fp32"  # the fp32 file is written either way
    if agrees:
        assert captured.err == ""
        props = quantize.load_session(int8).get_modelmeta().custom_metadata_map
        assert props["deepfusenet.int8_scheme"] == "vnni"
        assert props["deepfusenet.int8_targets"] == (
            "x86-64 CPUs with VNNI or AMX (avx512_vnni, avx_vnni or amx_int8)"
        )
        assert props["deepfusenet.int8_checked_on"] == fake.line()
        return
    assert not int8.exists() and sorted(p.name for p in out.parent.iterdir()) == ["m.onnx"]
    err = captured.err
    assert "below --min-agreement 99.0%" in err and fake.line() in err, err
    assert f"the verified float32 file is still written ({out})" in err
    if cpu == AVX2_CPU:
        assert lacks in err and "does not hold for the VNNI target either way" in err, err
        assert "export on the target, or use --int8-scheme portable" in err
    else:
        assert "lacks" not in err and "int8 dot products: avx512_vnni, amx_int8" in err, err


def test_an_unknown_int8_scheme_is_a_usage_error(run_folder, tmp_path, capsys):
    argv = export_args(run_folder / "deepfusenet.keras", tmp_path / "m.onnx", "--quantize", "int8")
    with pytest.raises(SystemExit) as exit_status:
        export.main([*argv, "--int8-scheme", "bogus"])
    assert exit_status.value.code == 2
    err = capsys.readouterr().err
    assert "--int8-scheme: invalid choice: 'bogus'" in err and "portable" in err, err
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="--int8-scheme must be one of portable, vnni, got 'x'"):
        exporter.run_export(
            exporter.ExportOptions(
                run_folder / "deepfusenet.keras", tmp_path / "m.onnx", int8_scheme="x"
            )
        )


def test_export_that_differs_from_keras_keeps_nothing(run_folder, tmp_path, monkeypatch, capsys):
    convert = onnx_export.keras_to_onnx

    def broken_converter(*args, **kwargs):
        model = convert(*args, **kwargs)
        for init in model.graph.initializer:
            if "predictions" in init.name and len(init.dims) == 2:
                array = onnx.numpy_helper.to_array(init) * 1.5
                init.CopyFrom(onnx.numpy_helper.from_array(array, init.name))
        return model

    monkeypatch.setattr(onnx_export, "keras_to_onnx", broken_converter)
    assert export.main(export_args(run_folder / "deepfusenet.keras", tmp_path / "m.onnx")) == 1
    assert "differs from Keras by" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("fp16_speed", "status"), [(2.0, 0), (0.5, 1)])
def test_fp16_is_kept_only_when_faster(
    run_folder, tmp_path, monkeypatch, capsys, fp16_speed, status
):
    def fake_speed(session, feeds, *, batch_size):
        return fp16_speed if ".fp16." in Path(session._model_path).name else 1.0

    monkeypatch.setattr(quantize, "pairs_per_second", fake_speed)
    out = tmp_path / "m.onnx"
    assert export.main(export_args(run_folder / "deepfusenet.keras", out, "--fp16")) == status
    captured = capsys.readouterr()
    assert f"{fp16_speed:.2f}x" in captured.out
    if status:
        assert "fp16 is not faster than float32" in captured.err
        assert "the verified float32 file is still written" in captured.err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx"]
    else:
        assert read_metadata(tmp_path / "m.fp16.onnx").precision == "fp16"


@keras.saving.register_keras_serializable(package="test_export_cli")
class IncompleteGamma(layers.Layer):
    """A layer whose TF op (Igamma) tf2onnx 1.17 cannot convert."""

    def call(self, x):
        return tf.math.igamma(x + 1.0, x + 2.0)


def test_bad_inputs_give_clear_errors(run_folder, tmp_path, capsys):
    model = run_folder / "deepfusenet.keras"
    cases = []
    cases.append((export_args(tmp_path / "none.keras", tmp_path / "a.onnx"), "does not exist"))
    (tmp_path / "weights.h5").write_bytes(b"\x89HDF")
    cases.append((export_args(tmp_path / "weights.h5", tmp_path / "a.onnx"), "not a Keras 3"))
    cases.append(
        (export_args(model, tmp_path / "no" / "a.onnx"), "output folder .* does not exist")
    )
    cases.append((export_args(model, tmp_path), "is a folder"))
    cases.append(
        (
            [*export_args(model, tmp_path / "a.onnx"), "--run-json", str(tmp_path / "r.json")],
            "r.json not found",
        )
    )
    (tmp_path / "bad.json").write_text("{not json")
    cases.append(
        (
            [*export_args(model, tmp_path / "a.onnx"), "--run-json", str(tmp_path / "bad.json")],
            r"bad\.json is not readable JSON",
        )
    )

    a, b = keras.Input((SIZE, SIZE, 3), name="rgb"), keras.Input((SIZE, SIZE, 3), name="ir")
    flat = layers.Flatten()(layers.Concatenate()([a, b]))
    wrong = write_run(
        tmp_path / "wrong", keras.Model([a, b], layers.Dense(2)(flat)), None, "deepfusenet"
    )
    cases.append((export_args(wrong, tmp_path / "a.onnx"), r"has inputs \['rgb', 'ir'\]; expected"))

    v, t = keras.Input((8, 8, 3), name="visual"), keras.Input((8, 8, 3), name="thermal")
    odd = layers.Flatten()(IncompleteGamma(name="odd_gamma")(v))
    merged = layers.Concatenate()([odd, layers.Flatten()(t)])
    unconvertible = keras.Model([v, t], layers.Dense(2, activation="softmax")(merged))
    run = write_run(tmp_path / "odd", unconvertible, None, "deepfusenet")
    (run.parent / "run.json").write_text(
        json.dumps({**json.loads((run.parent / "run.json").read_text()), "image_size": 8})
    )
    cases.append((export_args(run, tmp_path / "a.onnx"), r"op Igamma .*Keras layer 'odd_gamma'"))

    for argv, message in cases:
        assert export.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("export.py: error:"), err
        assert re.search(message, err), (message, err)
    assert not (tmp_path / "a.onnx").exists()


@pytest.mark.slow
def test_export_runs_as_a_script(run_folder, tmp_path):
    out = tmp_path / "script.onnx"
    result = subprocess.run(
        [sys.executable, "export.py", *export_args(run_folder / "deepfusenet.keras", out)],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert "fp32 ONNX vs Keras" in result.stdout and out.is_file()


def test_segmenter_loads_in_a_fresh_process_and_a_run_without_threshold_is_refused(tmp_path):
    from deepfusenet.models.segmenter import build_segmenter

    model = build_segmenter(weights="none", encoder_blocks=1, decoder_widths=(4,))
    save_model(model, tmp_path / "segmenter.keras")
    run = {"classes": CLASSES, "vegetation_classes": ["vegetation"], "image_size": 32}
    (tmp_path / "run.json").write_text(json.dumps({**run, "weights": "none"}))
    out = tmp_path / "segmenter.onnx"
    result = subprocess.run(  # a fresh process: export.py itself registers the custom layers
        [
            sys.executable,
            "export.py",
            "--model",
            str(tmp_path / "segmenter.keras"),
            "--out",
            str(out),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2, result.stderr
    assert "has no 'segment_threshold'" in result.stderr and not out.exists()
