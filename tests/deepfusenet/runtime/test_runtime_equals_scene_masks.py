"""The robot's mask is the mask Table 24 measured: the runtime and scene_masks agree pixel for pixel.

Both run the one windowed-inference loop (``deepfusenet.runtime.windowed_inference``); this test
holds them to it on a hand-built ONNX model (``test_runtime.write_colour_model``: vegetation =
green minus red of the window), including a centre-trained model (its label region, smaller than
the window, read from the ONNX metadata by both) and frames smaller than the window (padded by
both, where the runtime once shrank its window to the frame).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_runtime import SIZE, write_colour_model

from deepfusenet.runtime.vegetation_runtime import VegetationRuntime
from deepfusenet.runtime.vegetation_runtime import main as runtime_main
from deepfusenet.scenes.scene_masks import load_classifier, mask_scenes, vegetation_probability_map
from preprocessing.image_io import read_thermal, read_visual
from preprocessing.scene_io import write_scene


def patchy_frame(height: int, width: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Green and red 3 x 3 blocks with noise (so every window has its own probability), and IR."""
    rng = np.random.default_rng(seed)
    blocks = rng.random((height // 3 + 1, width // 3 + 1)) < 0.5
    green = np.kron(blocks, np.ones((3, 3), bool))[:height, :width]
    visual = np.where(green[..., None], [30, 190, 40], [180, 60, 40]).astype(np.float64)
    visual = np.clip(visual + rng.normal(0, 25, visual.shape), 0, 255).astype(np.uint8)
    thermal = rng.integers(0, 256, (height, width)).astype(np.float32)
    return visual, thermal


CASES = {
    # name: (frame height, width, model label region, window, stride)
    "whole_window_defaults": (21, 29, None, None, None),
    "centre_trained_defaults": (21, 29, 4, None, None),
    "centre_trained_wider_window": (23, 31, 6, 12, 3),
    "frame_smaller_than_window": (5, 6, None, None, None),
    "frame_shorter_than_window": (5, 17, None, None, None),
    "centre_trained_frame_shorter_than_window": (6, 19, 4, None, 2),
}


@pytest.mark.parametrize("case", CASES)
def test_runtime_and_scene_masks_give_the_same_probability_and_mask(tmp_path, case):
    height, width, label_region, window, stride = CASES[case]
    model = write_colour_model(tmp_path / "model.onnx", label_region=label_region)
    visual, thermal = patchy_frame(height, width)
    runtime = VegetationRuntime(model)
    classifier = load_classifier(model)
    assert runtime.info.label_region == classifier.label_region == label_region
    robot = runtime.probability_map(visual, thermal, window=window, stride=stride)
    measured = vegetation_probability_map(classifier, visual, thermal, window=window, stride=stride)
    assert robot.shape == (height, width) and robot.dtype == np.float32
    np.testing.assert_array_equal(robot, measured)
    # An operating point inside the probabilities' range, so the masks hold both classes.
    threshold = float(np.median(measured)) if width > SIZE else 0.5
    mask = runtime.vegetation_mask(
        visual, thermal, window=window, stride=stride, threshold=threshold
    )
    np.testing.assert_array_equal(mask, measured > threshold)
    if width > SIZE:
        assert 0 < mask.mean() < 1


def test_the_label_region_comes_from_the_metadata_and_changes_the_mask(tmp_path):
    visual, thermal = patchy_frame(21, 29)
    whole = VegetationRuntime(write_colour_model(tmp_path / "whole.onnx"))
    centre = VegetationRuntime(write_colour_model(tmp_path / "centre.onnx", label_region=4))
    by_centre = centre.probability_map(visual, thermal)
    assert not np.array_equal(by_centre, whole.probability_map(visual, thermal))
    np.testing.assert_array_equal(by_centre, whole.probability_map(visual, thermal, label_region=4))
    np.testing.assert_array_equal(  # the override wins over the metadata
        whole.probability_map(visual, thermal),
        centre.probability_map(visual, thermal, label_region=SIZE),
    )


def test_a_frame_smaller_than_the_window_is_padded_not_given_a_smaller_window(tmp_path):
    visual, thermal = patchy_frame(5, 6)
    runtime = VegetationRuntime(write_colour_model(tmp_path / "model.onnx"))
    padded = runtime.probability_map(visual, thermal)
    shrunk = runtime.probability_map(visual, thermal, window=5)  # the runtime's old default
    assert not np.array_equal(padded, shrunk)
    edge = np.pad(visual, ((0, SIZE - 5), (0, SIZE - 6), (0, 0)), mode="edge")
    one_window = runtime.vegetation_probability(edge, np.zeros((SIZE, SIZE), np.float32))[0]
    np.testing.assert_allclose(padded, one_window, rtol=1e-6)  # one padded window covers it all


@pytest.mark.parametrize("label_region", [None, 4])
def test_the_commands_write_the_same_mask_files(tmp_path, label_region):
    """runtime CLI and scene_masks' mask_scenes on the same scene files: identical mask PNGs."""
    model = write_colour_model(tmp_path / "model.onnx", label_region=label_region)
    for name, (height, width) in {"small": (6, 7), "wide": (21, 40)}.items():
        visual, thermal = patchy_frame(height, width, seed=len(name))
        write_scene(tmp_path / "scenes", name, visual, thermal.astype(np.uint8))
    argv = ["--model", str(model), "--visual", str(tmp_path / "scenes" / "visual")]
    argv += ["--thermal", str(tmp_path / "scenes" / "ir"), "--out", str(tmp_path / "robot")]
    assert runtime_main(argv) == 0
    mask_scenes(model, tmp_path / "scenes", tmp_path / "measured", show_progress=False)
    for name in ("small", "wide"):
        robot = cv2.imread(str(tmp_path / "robot" / f"{name}_mask.png"), cv2.IMREAD_UNCHANGED)
        measured = cv2.imread(
            str(tmp_path / "measured" / "masks" / f"{name}.png"), cv2.IMREAD_UNCHANGED
        )
        np.testing.assert_array_equal(robot, measured)
        visual = read_visual(tmp_path / "scenes" / "visual" / f"{name}.png")
        thermal = read_thermal(tmp_path / "scenes" / "ir" / f"{name}.png")
        assert robot.shape == visual.shape[:2] == thermal.shape
    assert 0 < (robot == 255).mean() < 1  # the wide scene's mask holds both classes
