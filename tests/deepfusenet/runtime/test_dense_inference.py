"""The runtime's dense path on a hand-built segmenter graph whose answer is known (no TensorFlow).

The graph: vegetation = sigmoid((mean over channels of visual - mean of thermal) / 10), output
``(batch, H, W, 1)`` of any H, W, as a segmenter export has.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from deepfusenet.runtime import dense_inference, score_omni, vegetation_runtime
from deepfusenet.runtime.dense_inference import DenseRuntime
from deepfusenet.runtime.onnx_metadata import ModelInfo, write_metadata
from preprocessing import omni

FILL = (123.68, 116.779, 103.939)


def _info(**changes) -> ModelInfo:
    values = dict(
        model_kind="segmenter",
        classes=("soil", "vegetation"),
        vegetation_classes=("vegetation",),
        inputs=("visual", "thermal"),
        output="vegetation",
        image_size=32,
        thermal_normalisation="percentile",
        weights="none",
        dense_output="vegetation_probability",
        threshold=0.7,
        missing_stream_pixel=FILL,
        modality_dropout=0.2,
    )
    return ModelInfo(**{**values, **changes})


def write_segmenter(path, info: ModelInfo | None = None):
    dims = ["batch", "height", "width", 3]
    inputs = [
        helper.make_tensor_value_info(n, TensorProto.FLOAT, dims) for n in ("visual", "thermal")
    ]
    output = helper.make_tensor_value_info("vegetation", TensorProto.FLOAT, [*dims[:3], 1])
    ten = helper.make_tensor("ten", TensorProto.FLOAT, [], [10.0])
    nodes = [
        helper.make_node("ReduceMean", ["visual"], ["v"], axes=[3], keepdims=1),
        helper.make_node("ReduceMean", ["thermal"], ["t"], axes=[3], keepdims=1),
        helper.make_node("Sub", ["v", "t"], ["d"]),
        helper.make_node("Div", ["d", "ten"], ["z"]),
        helper.make_node("Sigmoid", ["z"], ["vegetation"]),
    ]
    graph = helper.make_graph(nodes, "toy_segmenter", inputs, [output], initializer=[ten])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    write_metadata(model, info or _info())
    onnx.save(model, str(path))
    return path


def expected_probability(visual, thermal):
    difference = visual.astype(np.float64).mean(axis=2) - np.asarray(thermal, np.float64)
    return 1.0 / (1.0 + np.exp(-difference / 10.0))


def _read_mask(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) > 0


def test_metadata_round_trip_and_old_files_still_read():
    info = _info()
    back = ModelInfo.from_props(info.to_props())
    assert back == info and back.is_dense
    old = {k: v for k, v in info.to_props().items() if not k.endswith(("threshold", "pixel"))}
    old = {k: v for k, v in old.items() if not k.endswith(("dense_output", "modality_dropout"))}
    classifier = ModelInfo.from_props({**old, "deepfusenet.model_kind": "deepfusenet"})
    assert classifier.threshold is None and not classifier.is_dense
    with pytest.raises(ValueError, match="needs a dense_output"):
        _info(dense_output=None)
    with pytest.raises(ValueError, match=r"threshold must lie in \[0, 1\]"):
        _info(threshold=1.5)


def test_mask_has_the_frame_shape_and_the_threshold_of_the_metadata(tmp_path, frames, capsys):
    visual, thermal = frames
    model = write_segmenter(tmp_path / "seg.onnx")
    out = tmp_path / "out"
    args = ["--model", str(model), "--visual", str(tmp_path / "f.png")]
    args += ["--thermal", str(tmp_path / "ir" / "f.png"), "--out", str(out)]
    assert vegetation_runtime.main(args) == 0
    mask = _read_mask(out / "f_mask.png")
    probability = expected_probability(visual, thermal)
    assert mask.shape == (37, 53)
    assert np.array_equal(mask, probability > 0.7)  # the metadata's threshold, not 0.5
    assert "f: 1 pass" in capsys.readouterr().out
    assert vegetation_runtime.main([*args, "--threshold", "0.5"]) == 0
    assert np.array_equal(_read_mask(out / "f_mask.png"), probability > 0.5)


def test_missing_thermal_is_fed_the_fill_pixel_and_reported(tmp_path, frames, capsys):
    visual, _ = frames
    model = write_segmenter(tmp_path / "seg.onnx")
    out = tmp_path / "out"
    args = ["--model", str(model), "--visual", str(tmp_path / "f.png"), "--out", str(out)]
    assert vegetation_runtime.main(args) == 0
    assert "thermal missing: fed the training fill pixel" in capsys.readouterr().out
    fill_grey = np.full(visual.shape[:2], np.mean(FILL))
    assert np.array_equal(
        _read_mask(out / "f_mask.png"), expected_probability(visual, fill_grey) > 0.7
    )
    timing = json.loads((out / "timing.json").read_text())
    assert timing["frames"][0]["missing_stream"] == "thermal"
    assert timing["summary"]["frames_missing_thermal"] == 1
    assert "missing_stream" in (out / "timing.csv").read_text().splitlines()[0]


def test_missing_thermal_without_a_stored_fill_pixel_is_refused(tmp_path, frames):
    model = write_segmenter(tmp_path / "seg.onnx", _info(missing_stream_pixel=None))
    runtime = DenseRuntime(model)
    with pytest.raises(ValueError, match="no deepfusenet.missing_stream_pixel"):
        runtime.probability_map(frames[0], None)


def test_scale_runs_at_lower_resolution_and_resizes_back(tmp_path):
    model = write_segmenter(tmp_path / "seg.onnx")
    rows, cols = np.mgrid[0:60, 0:80]
    visual = np.repeat((rows * 2.0 + cols)[..., None], 3, axis=2).astype(np.float32)
    thermal = np.full((60, 80), 100.0, np.float32)
    full = DenseRuntime(model).probability_map(visual, thermal)
    half = DenseRuntime(model, scale=0.5).probability_map(visual, thermal)
    assert half.shape == full.shape == (60, 80)
    assert np.abs(half - full).mean() < 0.01 and not np.array_equal(half, full)
    assert dense_inference.scaled_shape((61, 83), 0.5) == (30, 42)
    with pytest.raises(ValueError, match=r"--scale 0: .*\(0, 1\]"):
        DenseRuntime(model, scale=0)


def test_dense_path_refuses_window_options_and_mismatched_frames(tmp_path, frames):
    runtime = DenseRuntime(write_segmenter(tmp_path / "seg.onnx"))
    with pytest.raises(ValueError, match="--window, --stride: a segmenter"):
        runtime.probability_map(frames[0], frames[1], window=32, stride=16)
    with pytest.raises(ValueError, match="differ in size"):
        runtime.probability_map(frames[0], frames[1][:30])
    with pytest.raises(ValueError, match="is a segmenter"):
        vegetation_runtime.VegetationRuntime(runtime.path)


def test_omni_score_of_a_perfect_and_an_empty_mask(tmp_path):
    panorama = (40, 160)
    truth = np.zeros(panorama, np.uint8)
    truth[10:30, 20:60] = 255
    geometry = {"center": [99.5, 79.5], "r_inner": 20.0, "r_outer": 75.0}
    maps = omni.rewrap_maps(geometry["center"], 20.0, 75.0, (160, 200), panorama)
    donut = omni.rewrap(truth, maps, interpolation=cv2.INTER_NEAREST)
    (tmp_path / "masks").mkdir()
    cv2.imwrite(str(tmp_path / "masks" / "d.png"), donut)
    (tmp_path / "geometry.json").write_text(json.dumps({"d": geometry}))
    predicted = tmp_path / "predicted"
    predicted.mkdir()
    cv2.imwrite(str(predicted / "d_mask.png"), truth)
    args = ["--predicted", str(predicted), "--masks", str(tmp_path / "masks")]
    args += ["--geometry", str(tmp_path / "geometry.json"), "--panorama", "40,160"]
    pooled, _ = score_omni.score_folder(predicted, tmp_path / "masks", {"d": geometry}, panorama)
    assert pooled["iou"] > 0.9  # donut round trip at nearest neighbour
    cv2.imwrite(str(predicted / "d_mask.png"), np.zeros(panorama, np.uint8))
    assert score_omni.main(args) == 0
    assert score_omni.score_folder(predicted, tmp_path / "masks", geometry, panorama)[0]["iou"] == 0
    (predicted / "d_mask.png").unlink()
    assert score_omni.main(args) == 2


def test_a_window_classifier_still_needs_thermal_and_takes_no_scale(tmp_path, frames, capsys):
    from tests.deepfusenet.runtime.test_runtime import write_colour_model

    model = write_colour_model(tmp_path / "classifier.onnx")
    args = [
        "--model",
        str(model),
        "--visual",
        str(tmp_path / "f.png"),
        "--out",
        str(tmp_path / "o"),
    ]
    assert vegetation_runtime.main(args) == 2
    assert "--thermal is required" in capsys.readouterr().err
    args += ["--thermal", str(tmp_path / "ir" / "f.png")]
    assert vegetation_runtime.main([*args, "--scale", "0.5"]) == 2
    assert "--scale is for segmenter exports" in capsys.readouterr().err
    assert isinstance(vegetation_runtime.open_runtime(model), vegetation_runtime.VegetationRuntime)
