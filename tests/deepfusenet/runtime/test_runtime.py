"""The robot runtime on a hand-built ONNX model whose answer is known (no TensorFlow needed).

The model: p(vegetation) = softmax([0, k * (mean(G) - mean(R)) / 255]) of the visual window, so a
green window is vegetation (p ~ 1) and a red one is not (p ~ 0); the thermal input is wired in
with a zero weight so both inputs exist, as in DeepFuseNet.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from deepfusenet.runtime.onnx_metadata import ModelInfo, write_metadata
from deepfusenet.runtime.vegetation_runtime import (
    VegetationRuntime,
    frame_pairs,
    main,
    to_model_input,
)
from preprocessing.image_io import THERMAL_NORMALISATION, resize_square
from preprocessing.scene_io import overlay

REPO = Path(__file__).resolve().parents[3]
SIZE = 8
GAIN = 20.0
GREEN = (0, 200, 0)
RED = (200, 0, 0)


def write_colour_model(
    path: Path,
    *,
    vegetation_classes=("vegetation",),
    inputs=("visual", "thermal"),
    image_size=SIZE,
    label_region=None,
) -> Path:
    """ONNX file: classes [non_vegetation, vegetation], vegetation logit from green minus red;
    ``label_region`` goes into the metadata as a centre-trained model's would."""
    nodes, reduced = [], []
    for name in inputs:
        nodes.append(
            helper.make_node("ReduceMean", [name], [f"{name}_mean"], axes=[1, 2], keepdims=0)
        )
        reduced.append(f"{name}_mean")
    nodes.append(helper.make_node("Concat", reduced, ["features"], axis=1))
    weights = np.zeros((3 * len(inputs), 2), dtype=np.float32)
    if "visual" in inputs:
        weights[0, 1], weights[1, 1] = -GAIN / 255.0, GAIN / 255.0  # red, green of the visual
    else:
        weights[0, 1] = GAIN / 255.0  # a thermal-only model: warmer = more vegetation
    nodes.append(helper.make_node("MatMul", ["features", "weights"], ["logits"]))
    nodes.append(helper.make_node("Softmax", ["logits"], ["probabilities"], axis=-1))
    shape = ["batch", image_size, image_size, 3]
    graph = helper.make_graph(
        nodes,
        "colour_rule",
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, shape) for n in inputs],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["batch", 2])],
        initializer=[numpy_helper.from_array(weights, "weights")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    info = ModelInfo(
        model_kind="deepfusenet",
        classes=("non_vegetation", "vegetation"),
        vegetation_classes=tuple(vegetation_classes),
        inputs=tuple(inputs),
        output="probabilities",
        image_size=image_size,
        thermal_normalisation=THERMAL_NORMALISATION,
        weights="none",
        label_region=label_region,
    )
    write_metadata(model, info)
    onnx.save(model, str(path))
    return path


@pytest.fixture
def model_path(tmp_path):
    return write_colour_model(tmp_path / "colour.onnx")


def half_green_frame(height: int, width: int) -> np.ndarray:
    frame = np.empty((height, width, 3), dtype=np.uint8)
    frame[:, : width // 2] = GREEN
    frame[:, width // 2 :] = RED
    return frame


def test_predict_pair_gives_known_probabilities(model_path):
    runtime = VegetationRuntime(model_path)
    green = np.full((SIZE, SIZE, 3), GREEN, dtype=np.uint8)
    red = np.full((SIZE, SIZE, 3), RED, dtype=np.uint8)
    thermal = np.zeros((SIZE, SIZE), dtype=np.float32)
    probabilities = runtime.predict_pair(np.stack([green, red]), np.stack([thermal, thermal]))
    logit = GAIN * 200 / 255
    expected_green = 1 / (1 + np.exp(-logit))
    assert probabilities.shape == (2, 2)
    np.testing.assert_allclose(probabilities[:, 1], [expected_green, 1 - expected_green], rtol=1e-5)
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0, rtol=1e-6)


def test_frames_of_another_size_are_resized_to_the_model_input(model_path):
    runtime = VegetationRuntime(model_path, batch_size=1)
    green = np.full((3 * SIZE, 2 * SIZE, 3), GREEN, dtype=np.uint8)
    probability = runtime.vegetation_probability(green, np.zeros(green.shape[:2]))
    assert probability.shape == (1,) and probability[0] > 0.999


def test_mask_follows_the_green_half(model_path):
    runtime = VegetationRuntime(model_path)
    frame = half_green_frame(2 * SIZE, 4 * SIZE)
    thermal = np.zeros(frame.shape[:2], dtype=np.float32)
    mask = runtime.vegetation_mask(frame, thermal, window=SIZE, stride=SIZE)
    expected = np.zeros(frame.shape[:2], dtype=bool)
    expected[:, : 2 * SIZE] = True
    np.testing.assert_array_equal(mask, expected)
    probability = runtime.probability_map(frame, thermal, window=SIZE, stride=SIZE // 2)
    assert probability.dtype == np.float32 and not np.isnan(probability).any()
    assert probability[:, 0].min() > 0.99 and probability[:, -1].max() < 0.01


def test_mask_is_strictly_above_the_threshold_as_the_comparison_scores_it(model_path):
    runtime = VegetationRuntime(model_path)
    grey = np.full((SIZE, 2 * SIZE, 3), 100, dtype=np.uint8)  # red == green: probability 0.5
    thermal = np.zeros(grey.shape[:2], dtype=np.float32)
    probability = runtime.probability_map(grey, thermal, window=SIZE, stride=SIZE)
    np.testing.assert_allclose(probability, 0.5, atol=1e-6)
    threshold = float(probability.max())
    assert not runtime.vegetation_mask(
        grey, thermal, window=SIZE, stride=SIZE, threshold=threshold
    ).any()


def test_vegetation_classes_come_from_the_metadata(tmp_path):
    inverted = write_colour_model(
        tmp_path / "inverted.onnx", vegetation_classes=("non_vegetation",)
    )
    runtime = VegetationRuntime(inverted)
    frame = half_green_frame(SIZE, 2 * SIZE)
    mask = runtime.vegetation_mask(frame, np.zeros(frame.shape[:2]), window=SIZE, stride=SIZE)
    assert not mask[:, :SIZE].any() and mask[:, SIZE:].all()


def test_single_stream_model_needs_only_its_input(tmp_path):
    path = write_colour_model(tmp_path / "visual.onnx", inputs=("visual",))
    runtime = VegetationRuntime(path)
    green = np.full((SIZE, SIZE, 3), GREEN, dtype=np.uint8)
    assert runtime.vegetation_probability(green, None)[0] > 0.999
    thermal_only = VegetationRuntime(write_colour_model(tmp_path / "t.onnx", inputs=("thermal",)))
    with pytest.raises(ValueError, match="model input 'thermal' needs a frame"):
        thermal_only.predict_pair(green, None)


def test_to_model_input_shapes():
    assert to_model_input(np.zeros((5, 7)), 4).shape == (1, 4, 4, 3)
    assert to_model_input(np.zeros((2, 5, 7)), 4).shape == (2, 4, 4, 3)
    batch = to_model_input(np.full((3, 4, 4, 3), 7, dtype=np.uint8), 4)
    assert batch.dtype == np.float32 and batch.shape == (3, 4, 4, 3) and (batch == 7).all()
    with pytest.raises(ValueError, match=r"got an array of shape \(2, 3, 4, 5, 6\)"):
        to_model_input(np.zeros((2, 3, 4, 5, 6)), 4)


@pytest.mark.parametrize("shape", [(24, 40, 3), (6, 40, 3), (3, 5, 3)])
def test_to_model_input_resizes_as_training_does(shape):
    """uint8 frames are resized in uint8 by image_io.resize_square, as pipeline.load_pair does."""
    frame = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    np.testing.assert_array_equal(to_model_input(frame, SIZE)[0], resize_square(frame, SIZE))
    thermal = frame[..., 0].astype(np.float32) + 0.25
    expected = np.repeat(resize_square(thermal, SIZE)[..., None], 3, axis=2)
    np.testing.assert_array_equal(to_model_input(thermal, SIZE)[0], expected)


def test_frames_of_different_sizes_are_refused(model_path):
    runtime = VegetationRuntime(model_path)
    with pytest.raises(ValueError, match="differ in size"):
        runtime.probability_map(np.zeros((16, 16, 3)), np.zeros((16, 12)))


def test_a_model_without_metadata_is_refused(tmp_path, model_path):
    bare = onnx.load(str(model_path))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(ValueError, match="lacks the DeepFuseNet metadata"):
        VegetationRuntime(tmp_path / "bare.onnx")
    with pytest.raises(ValueError, match="does not exist"):
        VegetationRuntime(tmp_path / "missing.onnx")


def test_overlay_tints_only_the_mask():
    frame = np.full((2, 2, 3), 100, dtype=np.uint8)
    mask = np.array([[True, False], [False, False]])
    out = overlay(frame, mask)
    assert out[0, 0, 1] > 100 and out[0, 0, 0] < 100
    np.testing.assert_array_equal(out[1], frame[1])


def _write(path: Path, rgb_or_grey: np.ndarray) -> Path:
    image = rgb_or_grey[:, :, ::-1] if rgb_or_grey.ndim == 3 else rgb_or_grey
    cv2.imwrite(str(path), image)
    return path


def test_cli_on_folders_writes_masks_overlays_and_timings(tmp_path, model_path, capsys):
    for folder in ("visual", "ir"):
        (tmp_path / folder).mkdir()
    for name in ("a", "b"):
        _write(tmp_path / "visual" / f"{name}.png", half_green_frame(SIZE, 2 * SIZE))
        _write(tmp_path / "ir" / f"{name}.png", np.full((SIZE, 2 * SIZE), 90, dtype=np.uint8))
    out = tmp_path / "out"
    argv = ["--model", str(model_path), "--visual", str(tmp_path / "visual")]
    argv += ["--thermal", str(tmp_path / "ir"), "--out", str(out), "--stride", str(SIZE)]
    started = time.perf_counter()
    assert main(argv) == 0
    wall_s = time.perf_counter() - started
    mask = cv2.imread(str(out / "a_mask.png"), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and mask.shape == (SIZE, 2 * SIZE)
    assert (mask[:, :SIZE] == 255).all() and (mask[:, SIZE:] == 0).all()
    assert cv2.imread(str(out / "b_overlay.png")).shape == (SIZE, 2 * SIZE, 3)
    timing = json.loads((out / "timing.json").read_text())
    assert timing["summary"]["frames"] == 2 and timing["summary"]["frames_per_s"] > 0
    assert [f["name"] for f in timing["frames"]] == ["a", "b"]
    assert timing["frames"][0]["windows"] == 2
    assert timing["frames"][0]["vegetation_fraction"] == pytest.approx(0.5)
    rows = list(csv.DictReader((out / "timing.csv").open()))
    assert len(rows) == 2 and float(rows[1]["total_s"]) > 0
    # Seconds, measured: each frame's total is its parts' sum, the frames fit in the call's wall
    # time, the rate is frames over their summed totals, and the CSV says what the JSON says.
    totals = [frame["total_s"] for frame in timing["frames"]]
    for frame in timing["frames"]:
        parts = sum(frame[key] for key in ("read_s", "unwrap_s", "infer_s", "write_s"))
        assert frame["total_s"] == pytest.approx(parts, rel=1e-6, abs=1e-9)
        assert frame["infer_s"] > 0 and frame["write_s"] > 0
    assert 0 < sum(totals) <= wall_s
    assert timing["summary"]["frames_per_s"] == pytest.approx(2 / sum(totals), rel=1e-6)
    assert [float(row["total_s"]) for row in rows] == pytest.approx(totals, rel=1e-4)
    printed = capsys.readouterr().out
    assert "a: 2 windows" in printed and "frames/s" in printed


def donut_pair(tmp_path: Path) -> tuple[Path, Path]:
    """64x64 donut around (32, 32): green above the centre row (theta in [0, pi]), red below."""
    visual = np.empty((64, 64, 3), dtype=np.uint8)
    visual[:33], visual[33:] = GREEN, RED
    thermal = np.full((64, 64), 128, dtype=np.uint8)
    return _write(tmp_path / "donut.png", visual), _write(tmp_path / "donut_ir.png", thermal)


@pytest.mark.parametrize("geometry_source", ["donut_centre", "calib", "geometry"])
def test_cli_unwraps_donut_frames_first(tmp_path, model_path, geometry_source):
    visual, thermal = donut_pair(tmp_path)
    argv = ["--model", str(model_path), "--visual", str(visual), "--thermal", str(thermal)]
    argv += ["--out", str(tmp_path / "out"), "--panorama", "16,64", "--window", "16"]
    argv += ["--stride", "16"]
    if geometry_source == "donut_centre":
        argv += ["--donut-centre", "32,32", "--r-inner", "5", "--r-outer", "30"]
    elif geometry_source == "calib":
        calib = {
            "K": [[100, 0, 32], [0, 100, 32], [0, 0, 1]],
            "unwrap": {"r_inner": 5, "r_outer": 30},
        }
        (tmp_path / "calib.json").write_text(json.dumps(calib))
        argv += ["--calib", str(tmp_path / "calib.json")]
    else:
        geometry = {"donut": {"center": [32, 32], "r_inner": 5, "r_outer": 30}}
        (tmp_path / "geometry.json").write_text(json.dumps(geometry))
        argv += ["--geometry", str(tmp_path / "geometry.json")]
    assert main(argv) == 0
    mask = cv2.imread(str(tmp_path / "out" / "donut_mask.png"), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (16, 64)  # the panorama, columns = azimuth 0..2 pi
    assert (mask[:, :32] == 255).all() and (mask[:, 32:] == 0).all()


def test_cli_reports_bad_input(tmp_path, model_path, capsys):
    visual, thermal = donut_pair(tmp_path)
    argv = ["--model", str(model_path), "--visual", str(visual), "--thermal", str(tmp_path)]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert "must both be files or both be folders" in capsys.readouterr().err
    argv = ["--model", str(model_path), "--visual", str(visual), "--thermal", str(thermal)]
    assert main([*argv, "--out", str(tmp_path / "o"), "--donut-centre", "32,32"]) == 2
    assert "--donut-centre needs --r-inner and --r-outer" in capsys.readouterr().err


def test_unpaired_frames_are_named(tmp_path):
    (tmp_path / "v").mkdir(), (tmp_path / "t").mkdir()
    _write(tmp_path / "v" / "one.png", np.zeros((4, 4), np.uint8))
    _write(tmp_path / "v" / "two.png", np.zeros((4, 4), np.uint8))
    _write(tmp_path / "t" / "one.png", np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"have no IR image in .*: two\.png"):
        frame_pairs(tmp_path / "v", tmp_path / "t")


def test_frames_sharing_a_stem_are_refused(tmp_path):
    (tmp_path / "v").mkdir(), (tmp_path / "t").mkdir()
    for name in ("one.png", "one.jpg"):
        _write(tmp_path / "v" / name, np.zeros((4, 4), np.uint8))
    _write(tmp_path / "t" / "one.png", np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"has two images named 'one' \(one\.jpg, one\.png\)"):
        frame_pairs(tmp_path / "v", tmp_path / "t")


def test_importing_the_runtime_imports_no_tensorflow():
    code = (
        "import sys, deepfusenet.runtime.vegetation_runtime, deepfusenet.runtime.onnx_metadata; "
        "print(sorted(m for m in ('tensorflow', 'keras', 'tf2onnx') if m in sys.modules))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "[]"


def test_runtime_cli_runs_where_tensorflow_cannot_be_imported(tmp_path, model_path):
    visual, thermal = donut_pair(tmp_path)
    code = (
        "import sys; sys.modules['tensorflow'] = None; sys.modules['keras'] = None; "
        "from deepfusenet.runtime.vegetation_runtime import main; sys.exit(main(sys.argv[1:]))"
    )
    argv = ["--model", str(model_path), "--visual", str(visual), "--thermal", str(thermal)]
    argv += ["--out", str(tmp_path / "out"), "--donut-centre", "32,32", "--r-inner", "5"]
    argv += ["--r-outer", "30", "--panorama", "16,64"]
    result = subprocess.run(
        [sys.executable, "-c", code, *argv], cwd=REPO, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "out" / "donut_mask.png").is_file()


def _registration_file(path: Path, matrix, shape, omni=None) -> Path:
    from preprocessing.registration_file import FORMAT, FORMAT_VERSION

    document = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model": "translation",
        "per_frame": False,
        "matrix": matrix,
        "visual_shape": list(shape),
        "thermal_shape": list(shape),
        "omni": omni,
        "pairs": {"a": {"matrix": matrix}},
    }
    path.write_text(json.dumps(document))
    return path


def test_cli_warps_the_thermal_frame_by_the_registration_first(tmp_path, capsys):
    model = write_colour_model(tmp_path / "thermal.onnx", inputs=("thermal",))  # warm = vegetation
    for folder in ("visual", "ir"):
        (tmp_path / folder).mkdir()
    thermal = np.zeros((SIZE, 4 * SIZE), np.uint8)
    thermal[:, SIZE : 2 * SIZE] = 255  # the thermal camera sees the warm patch 8 px to the right
    _write(tmp_path / "visual" / "a.png", half_green_frame(SIZE, 4 * SIZE))
    _write(tmp_path / "ir" / "a.png", thermal)
    shift = [[1.0, 0.0, -float(SIZE)], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    registration = _registration_file(tmp_path / "reg.json", shift, thermal.shape)
    argv = ["--model", str(model), "--visual", str(tmp_path / "visual")]
    argv += ["--thermal", str(tmp_path / "ir"), "--stride", str(SIZE)]
    assert main([*argv, "--out", str(tmp_path / "plain")]) == 0
    plain = cv2.imread(str(tmp_path / "plain" / "a_mask.png"), cv2.IMREAD_UNCHANGED)
    assert (plain[:, SIZE : 2 * SIZE] == 255).all() and not plain[:, :SIZE].any()
    assert main([*argv, "--out", str(tmp_path / "reg"), "--registration", str(registration)]) == 0
    mask = cv2.imread(str(tmp_path / "reg" / "a_mask.png"), cv2.IMREAD_UNCHANGED)
    assert (mask[:, :SIZE] == 255).all() and not mask[:, SIZE:].any()
    summary = json.loads((tmp_path / "reg" / "timing.json").read_text())["summary"]
    assert summary["registration"]["file"] == str(registration)
    assert summary["registration"]["matrix"] == shift
    assert (
        json.loads((tmp_path / "plain" / "timing.json").read_text())["summary"]["registration"]
        is None
    )


def test_cli_refuses_a_registration_of_other_frames_or_two_unwraps(tmp_path, model_path, capsys):
    visual, thermal = donut_pair(tmp_path)
    argv = ["--model", str(model_path), "--visual", str(visual), "--thermal", str(thermal)]
    other = _registration_file(tmp_path / "other.json", np.eye(3).tolist(), (32, 32))
    assert main([*argv, "--out", str(tmp_path / "o"), "--registration", str(other)]) == 2
    assert "made for thermal frames of 32x32" in capsys.readouterr().err
    geometry = {"center": [32, 32], "r_inner": 5, "r_outer": 30}
    omni = {"visual": geometry, "ir": geometry, "panorama_shape": [16, 64]}
    od = _registration_file(tmp_path / "od.json", np.eye(3).tolist(), (16, 64), omni)
    argv += ["--donut-centre", "32,32", "--r-inner", "5", "--r-outer", "30"]
    assert main([*argv, "--out", str(tmp_path / "o"), "--registration", str(od)]) == 2
    assert "is an O-D rig's" in capsys.readouterr().err
