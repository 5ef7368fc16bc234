"""Scene masks: pooling known answers, vegetation-class sums, Keras and ONNX loading, refusals."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfusenet.scenes.scene_masks import (
    WindowClassifier,
    add_windowing_options,
    load_classifier,
    mask_scenes,
    scene_probability_map,
    vegetation_probability_map,
)
from preprocessing.scene_io import write_scene

CLASSES = ["grass", "non_vegetation", "trees"]
VEGETATION = ["grass", "trees"]


def red_fraction_classifier(image_size: int, seen: list | None = None) -> WindowClassifier:
    """Vegetation probability = fraction of the window's pixels with red > 128, split over 2 classes."""

    def predict(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
        if seen is not None:
            seen.append((visual.shape, thermal.shape, visual.dtype))
        share = (visual[..., 0] > 128).mean(axis=(1, 2))
        return np.stack([0.25 * share, 1.0 - share, 0.75 * share], axis=1)

    return WindowClassifier(predict, CLASSES, VEGETATION, image_size, "red-fraction stand-in")


def test_pooling_known_answer_with_overlap():
    # 8 x 12 frame, window 8, stride 4: windows at columns 0 and 4. Red in columns 0-3 only:
    # window 0 sees 50 % red, window 1 none. Columns 0-3 are covered by window 0 alone (0.5),
    # columns 4-7 by both (0.25), columns 8-11 by window 1 alone (0).
    visual = np.zeros((8, 12, 3), np.uint8)
    visual[:, :4, 0] = 255
    thermal = np.zeros((8, 12), np.float32)
    probability = vegetation_probability_map(
        red_fraction_classifier(8), visual, thermal, window=8, stride=4
    )
    expected = np.repeat(np.array([[0.5] * 4 + [0.25] * 4 + [0.0] * 4], np.float32), 8, axis=0)
    np.testing.assert_allclose(probability, expected, atol=1e-6)


def test_tiles_without_overlap_reproduce_the_tile_answer_and_batching_does_not_matter():
    rng = np.random.default_rng(0)
    tiles = rng.random((3, 4)) > 0.5
    visual = np.kron(tiles, np.ones((8, 8)))[:, :, None].repeat(3, axis=2).astype(np.uint8) * 255
    thermal = np.zeros(visual.shape[:2], np.float32)
    classifier = red_fraction_classifier(8)
    full = vegetation_probability_map(classifier, visual, thermal, window=8, stride=8, batch_size=5)
    np.testing.assert_allclose(full, np.kron(tiles, np.ones((8, 8))), atol=1e-6)
    one_by_one = vegetation_probability_map(
        classifier, visual, thermal, window=8, stride=8, batch_size=1
    )
    np.testing.assert_array_equal(full, one_by_one)


def test_windows_are_resized_to_the_model_input_and_small_frames_padded():
    seen: list = []
    classifier = red_fraction_classifier(4, seen)
    visual = np.full((10, 14, 3), 255, np.uint8)
    probability = vegetation_probability_map(
        classifier, visual, np.zeros((10, 14), np.float32), window=16, batch_size=2
    )
    assert probability.shape == (10, 14)
    np.testing.assert_allclose(probability, 1.0, atol=1e-6)
    assert seen[0] == ((1, 4, 4, 3), (1, 4, 4, 3), np.float32)


def test_refusals():
    classifier = red_fraction_classifier(8)
    with pytest.raises(ValueError, match="of the same size"):
        vegetation_probability_map(
            classifier, np.zeros((8, 8, 3), np.uint8), np.zeros((8, 9), np.float32)
        )
    with pytest.raises(ValueError, match="must be positive"):
        vegetation_probability_map(
            classifier, np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32), batch_size=0
        )
    bad = WindowClassifier(lambda v, t: np.zeros((len(v), 2)), CLASSES, VEGETATION, 8, "bad")
    with pytest.raises(ValueError, match=r"returned shape \(1, 2\); expected \(N, 3\)"):
        vegetation_probability_map(bad, np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32))


def save_tiny_run(folder: Path, image_size: int = 8) -> Path:
    """A two-input Keras model (mean of the visual window's red -> softmax) with its run.json."""
    import keras
    from keras import layers

    from deepfusenet.models.model_io import save_model

    visual = keras.Input((image_size, image_size, 3), name="visual")
    thermal = keras.Input((image_size, image_size, 3), name="thermal")
    pooled = layers.Concatenate()(
        [layers.GlobalAveragePooling2D()(visual), layers.GlobalAveragePooling2D()(thermal)]
    )
    dense = layers.Dense(3, activation="softmax")
    model = keras.Model({"visual": visual, "thermal": thermal}, dense(pooled))
    kernel = np.zeros((6, 3), np.float32)
    kernel[0] = [0.02, -0.04, 0.02]  # red pushes grass and trees up, non_vegetation down
    dense.set_weights([kernel, np.array([0.0, 2.5, 0.0], np.float32)])
    folder.mkdir(parents=True, exist_ok=True)
    save_model(model, folder / "deepfusenet.keras")
    run = {
        "classes": CLASSES,
        "vegetation_classes": VEGETATION,
        "image_size": image_size,
        "weights": "none",
    }
    (folder / "run.json").write_text(json.dumps(run))
    return folder


def test_keras_run_folder_gives_the_models_own_probability(tmp_path):
    run = save_tiny_run(tmp_path / "run")
    classifier = load_classifier(run)
    assert classifier.classes == CLASSES and classifier.image_size == 8
    visual = np.zeros((8, 16, 3), np.uint8)
    visual[:, 8:, 0] = 200
    probability = vegetation_probability_map(
        classifier, visual, np.zeros((8, 16), np.float32), stride=8
    )
    red = np.array([0.0, 200.0])
    logits = np.stack([0.02 * red, 2.5 - 0.04 * red, 0.02 * red], axis=1)
    softmax = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    expected = softmax[:, 0] + softmax[:, 2]
    np.testing.assert_allclose(probability[0, [0, 8]], expected, atol=1e-5)
    assert expected[1] > 0.5 > expected[0]


def test_keras_loading_refusals(tmp_path):
    run = save_tiny_run(tmp_path / "run")
    with pytest.raises(ValueError, match="has no deepfusenet.keras"):
        load_classifier(tmp_path)
    (run / "run.json").write_text(
        json.dumps({"classes": CLASSES, "vegetation_classes": ["moss"], "image_size": 8})
    )
    with pytest.raises(ValueError, match=r"vegetation_classes \['moss'\] are not among classes"):
        load_classifier(run)
    (run / "run.json").unlink()
    with pytest.raises(ValueError, match="run.json is missing"):
        load_classifier(run / "deepfusenet.keras")
    with pytest.raises(ValueError, match="neither a run folder"):
        (tmp_path / "model.h5").write_bytes(b"x")
        load_classifier(tmp_path / "model.h5")
    with pytest.raises(ValueError, match="does not exist"):
        load_classifier(tmp_path / "nothing.onnx")


def test_onnx_model_reads_its_metadata(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    from deepfusenet.runtime.onnx_metadata import ModelInfo, write_metadata

    # probabilities = softmax([mean(visual), mean(thermal)]) over classes [vegetation, non_vegetation]
    nodes = [
        helper.make_node("ReduceMean", ["visual"], ["v"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["thermal"], ["t"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Unsqueeze", ["v", "axis"], ["v1"]),
        helper.make_node("Unsqueeze", ["t", "axis"], ["t1"]),
        helper.make_node("Concat", ["v1", "t1"], ["logits"], axis=1),
        helper.make_node("Softmax", ["logits"], ["probabilities"], axis=1),
    ]
    shape = ["batch", 4, 4, 3]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, shape) for n in ("visual", "thermal")],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["batch", 2])],
        initializer=[helper.make_tensor("axis", TensorProto.INT64, [1], [1])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    info = ModelInfo(
        model_kind="deepfusenet",
        classes=("vegetation", "non_vegetation"),
        vegetation_classes=("vegetation",),
        inputs=("visual", "thermal"),
        output="probabilities",
        image_size=4,
        thermal_normalisation="test",
        weights="none",
    )
    write_metadata(model, info)
    path = tmp_path / "tiny.onnx"
    onnx.save(model, path)
    classifier = load_classifier(path)
    assert classifier.classes == ["vegetation", "non_vegetation"] and classifier.image_size == 4
    visual = np.full((4, 8, 3), 2, np.uint8)
    thermal = np.ones((4, 8), np.float32)
    probability = vegetation_probability_map(classifier, visual, thermal, stride=4)
    np.testing.assert_allclose(probability, 1 / (1 + np.exp(-1.0)), atol=1e-6)  # softmax([2, 1])[0]


def test_mask_scenes_writes_probability_and_mask(tmp_path, capsys):
    visual = np.zeros((8, 16, 3), np.uint8)
    visual[:, :8, 0] = 255
    for name in ("a", "b", "c", "d", "e"):
        write_scene(tmp_path / "scenes", name, visual, np.zeros((8, 16), np.uint8))
    seconds = mask_scenes(
        red_fraction_classifier(8), tmp_path / "scenes", tmp_path / "out", stride=8, threshold=0.5
    )
    assert sorted(seconds) == ["a", "b", "c", "d", "e"]
    mask = cv2.imread(str(tmp_path / "out" / "masks" / "c.png"), cv2.IMREAD_UNCHANGED)
    probability = cv2.imread(str(tmp_path / "out" / "probability" / "c.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(mask[:, :8], 255)
    np.testing.assert_array_equal(mask[:, 8:], 0)
    np.testing.assert_array_equal(probability[:, :8], 255)
    assert "scenes [" in capsys.readouterr().err  # the progress bar, 5 scenes
    with pytest.raises(ValueError, match="must be a probability"):
        mask_scenes(
            red_fraction_classifier(8), tmp_path / "scenes", tmp_path / "out", threshold=1.5
        )


def test_centre_pooling_known_answer():
    # 8 x 16 frame, window 8, stride 4: windows at columns 0, 4, 8 see red shares 1, 0.5, 0. Their
    # 4 x 4 centres cover rows 2-5 and columns 2-5, 6-9, 10-13; every other pixel falls back to the
    # whole-window average (1, 0.75, 0.25, 0 over columns 0-3, 4-7, 8-11, 12-15).
    visual = np.zeros((8, 16, 3), np.uint8)
    visual[:, :8, 0] = 255
    probability = vegetation_probability_map(
        red_fraction_classifier(8),
        visual,
        np.zeros((8, 16), np.float32),
        window=8,
        stride=4,
        label_region=4,
    )
    whole = np.repeat([1.0, 0.75, 0.25, 0.0], 4)
    np.testing.assert_allclose(
        probability[[0, 1, 6, 7]], np.repeat(whole[None], 4, axis=0), atol=1e-6
    )
    centres = np.array([1.0] * 6 + [0.5] * 4 + [0.0] * 6, np.float32)
    np.testing.assert_allclose(probability[2:6], np.repeat(centres[None], 4, axis=0), atol=1e-6)
    with pytest.raises(ValueError, match=r"label_region \(9\) must lie in 1..window \(8\)"):
        vegetation_probability_map(
            red_fraction_classifier(8),
            visual,
            np.zeros((8, 16), np.float32),
            window=8,
            label_region=9,
        )


def test_scene_probability_map_reads_the_scene_files_like_the_arrays(tmp_path):
    visual = np.zeros((8, 16, 3), np.uint8)
    visual[:, 4:12, 0] = 255
    thermal = np.full((8, 16), 40, np.uint8)
    scene = write_scene(tmp_path / "scenes", "s", visual, thermal)
    seen: list = []
    classifier = red_fraction_classifier(8, seen)
    from_files = scene_probability_map(classifier, scene, stride=4, batch_size=2)
    from_arrays = vegetation_probability_map(
        classifier, visual, thermal.astype(np.float32), stride=4, batch_size=2
    )
    np.testing.assert_array_equal(from_files, from_arrays)
    assert from_files.shape == (8, 16)
    assert seen[0][0][1:] == (8, 8, 3) and seen[0][1][1:] == (8, 8, 3)


def test_windowing_options_parse_with_their_defaults():
    parser = argparse.ArgumentParser()
    add_windowing_options(parser.add_argument_group("net"))
    defaults = vars(parser.parse_args([]))
    assert defaults == {"window": None, "stride": None, "batch_size": 32, "label_region": None}
    given = parser.parse_args(
        ["--window", "24", "--stride", "12", "--batch-size", "4", "--label-region", "8"]
    )
    assert (given.window, given.stride, given.batch_size, given.label_region) == (24, 12, 4, 8)


def test_keras_run_json_label_region_is_the_default_pooling_region(tmp_path):
    run = save_tiny_run(tmp_path / "run")
    assert load_classifier(run).label_region is None
    settings = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**settings, "label_region": 4}))
    classifier = load_classifier(run)
    assert classifier.label_region == 4
    visual = np.zeros((8, 24, 3), np.uint8)
    visual[:, :10, 0] = 200
    thermal = np.zeros((8, 24), np.float32)
    by_model = vegetation_probability_map(classifier, visual, thermal, stride=4)
    explicit = vegetation_probability_map(classifier, visual, thermal, stride=4, label_region=4)
    whole = vegetation_probability_map(classifier, visual, thermal, stride=4, label_region=8)
    np.testing.assert_array_equal(by_model, explicit)
    assert not np.array_equal(by_model, whole)
    (run / "run.json").write_text(json.dumps({**settings, "label_region": "centre"}))
    with pytest.raises(ValueError, match="label_region must be an integer"):
        load_classifier(run)
