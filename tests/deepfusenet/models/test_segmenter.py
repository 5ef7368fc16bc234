"""The dense two-stream segmenter: shapes, ranges, padding, freezing, save/load, missing stream."""

from __future__ import annotations

import numpy as np
import pytest

from deepfusenet.data.modality_dropout import missing_stream_frame
from deepfusenet.models.model_io import load_model, save_model
from deepfusenet.models.segmenter import (
    MISSING_STREAM_PIXEL,
    build_segmenter,
    encoder_stride,
    segmenter_gflops,
)


def frames(height: int, width: int, batch: int = 1, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        stream: rng.uniform(0, 255, (batch, height, width, 3)).astype(np.float32)
        for stream in ("visual", "thermal")
    }


@pytest.fixture(scope="module")
def model():
    return build_segmenter(weights="none", encoder_blocks=3)


@pytest.mark.parametrize(("height", "width"), [(32, 32), (33, 47), (41, 64), (7, 9)])
def test_output_has_the_input_size_and_a_probability_range(model, height, width):
    out = model.predict(frames(height, width, batch=2), verbose=0)
    assert out.shape == (2, height, width, 1)
    assert out.dtype == np.float32
    assert np.all((out >= 0) & (out <= 1))


def test_padding_does_not_change_the_pixels_it_keeps():
    # a frame already a multiple of the stride, and the same frame with one extra row/column:
    # zero padding inside the model must reproduce the first frame's answer in its pixels
    model = build_segmenter(weights="none", encoder_blocks=2)
    base = frames(32, 32)
    out = model.predict(base, verbose=0)
    padded = model.predict({k: v[:, :31, :31] for k, v in base.items()}, verbose=0)
    assert padded.shape == (1, 31, 31, 1)
    # the pixels far from the cut see the same context
    np.testing.assert_allclose(padded[0, :20, :20], out[0, :20, :20], atol=0.2)


def test_softmax_output_for_class_ids():
    model = build_segmenter(weights="none", encoder_blocks=2, n_classes=4)
    out = model.predict(frames(19, 23), verbose=0)
    assert out.shape == (1, 19, 23, 4)
    np.testing.assert_allclose(out.sum(axis=-1), 1.0, atol=1e-5)
    assert model.output_names == ["classes"]


def test_inputs_and_output_are_named_for_export(model):
    assert sorted(tensor.name for tensor in model.inputs) == ["thermal", "visual"]
    assert model.output_names == ["vegetation"]
    assert {layer.name for layer in model.layers} >= {"visual_vgg16", "thermal_vgg16"}


def test_freeze_blocks_freezes_only_the_lowest_blocks():
    model = build_segmenter(weights="none", encoder_blocks=3, freeze_blocks=2)
    encoder = model.get_layer("visual_vgg16")
    assert not encoder.get_layer("block2_conv2").trainable
    assert encoder.get_layer("block3_conv1").trainable
    frozen = build_segmenter(weights="none", encoder_blocks=3, freeze_blocks=0)
    assert len(model.trainable_weights) < len(frozen.trainable_weights)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"encoder_blocks": 0}, "encoder_blocks"),
        ({"encoder_blocks": 2, "freeze_blocks": 3}, "freeze_blocks"),
        ({"n_classes": 2}, "binary case"),
        ({"weights": "nowhere.h5"}, "does not exist"),
    ],
)
def test_bad_options_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        build_segmenter(**{"weights": "none", **options})


def test_save_and_load_round_trip(tmp_path):
    model = build_segmenter(weights="none", encoder_blocks=2)
    path = save_model(model, tmp_path / "segmenter.keras")
    loaded = load_model(path, compile=False)
    x = frames(21, 30)
    np.testing.assert_array_equal(model.predict(x, verbose=0), loaded.predict(x, verbose=0))


def test_missing_stream_pixel_is_zero_after_the_caffe_preprocessing(model):
    frame = missing_stream_frame(5, 6)
    assert frame.shape == (5, 6, 3) and frame.dtype == np.float32
    assert tuple(frame[0, 0]) == pytest.approx(MISSING_STREAM_PIXEL)
    normalised = model.get_layer("thermal_caffe_preprocess")(frame[None])
    assert np.array_equal(np.asarray(normalised), np.zeros((1, 5, 6, 3), np.float32))


def test_gflops_are_counted_from_the_layers():
    # blocks 1 at H x W: caffe 1x1 (3->3), conv1 3->64, conv2 64->64, fuse 1x1 128->16, head 16->1,
    # per stream for the first three; exact count by hand
    height, width = 8, 16
    pixels = height * width
    per_stream = 2 * pixels * (3 * 3 + 9 * 3 * 64 + 9 * 64 * 64)
    expected = 2 * per_stream + 2 * pixels * (128 * 16 + 16 * 1)
    assert segmenter_gflops(height, width, encoder_blocks=1) == pytest.approx(expected / 1e9)
    assert encoder_stride(4) == 8
