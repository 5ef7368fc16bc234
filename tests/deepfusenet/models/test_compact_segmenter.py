"""The compact two-stream segmenter: shapes, missing stream, save/load, GFLOP bound, options."""

from __future__ import annotations

import keras
import numpy as np
import pytest

from deepfusenet.data.modality_dropout import missing_stream_frame
from deepfusenet.models.compact_segmenter import (
    build_compact_segmenter,
    compact_segmenter_gflops,
)
from deepfusenet.models.model_io import load_model, save_model
from deepfusenet.models.segmenter import segmenter_gflops


def frames(height: int, width: int, batch: int = 1, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        stream: rng.uniform(0, 255, (batch, height, width, 3)).astype(np.float32)
        for stream in ("visual", "thermal")
    }


@pytest.fixture(scope="module")
def model():
    return build_compact_segmenter()


@pytest.mark.parametrize(("height", "width"), [(32, 32), (33, 47), (41, 64), (7, 9), (1, 3)])
def test_output_has_the_input_size_and_a_probability_range(model, height, width):
    out = model.predict(frames(height, width, batch=2), verbose=0)
    assert out.shape == (2, height, width, 1)
    assert out.dtype == np.float32
    assert np.all((out >= 0) & (out <= 1))


def test_inputs_and_output_are_named_for_export(model):
    assert sorted(tensor.name for tensor in model.inputs) == ["thermal", "visual"]
    assert model.output_names == ["vegetation"]
    assert model.name == "compact_deepfusenet"
    # the int8 export keeps the layers named *preprocess* and *_padded* float32
    assert {"visual_compact_preprocess", "thermal_compact_preprocess", "vegetation_padded"} <= {
        layer.name for layer in model.layers
    }


def test_softmax_output_for_class_ids():
    model = build_compact_segmenter(widths=(4, 8), n_classes=3)
    out = model.predict(frames(19, 23), verbose=0)
    assert out.shape == (1, 19, 23, 3)
    np.testing.assert_allclose(out.sum(axis=-1), 1.0, atol=1e-5)
    assert model.output_names == ["classes"]


@pytest.mark.parametrize("stream", ["visual", "thermal"])
def test_missing_stream_pixel_is_zero_after_the_normalisation(model, stream):
    frame = missing_stream_frame(5, 6)[None]
    normalised = model.get_layer(f"{stream}_compact_preprocess")(frame)
    assert np.array_equal(np.asarray(normalised), np.zeros((1, 5, 6, 3), np.float32))
    # and a real pixel is not: the layer is a normalisation, not a zeroing
    assert (
        np.abs(np.asarray(model.get_layer(f"{stream}_compact_preprocess")(frame + 64))).min() > 0.5
    )


def test_a_missing_stream_is_a_valid_input_and_changes_the_answer(model):
    x = frames(24, 40)
    down = {**x, "thermal": missing_stream_frame(24, 40)[None]}
    both, one = model.predict(x, verbose=0), model.predict(down, verbose=0)
    assert one.shape == both.shape and np.all(np.isfinite(one))
    assert not np.allclose(one, both)


def test_preprocessing_is_frozen_and_the_rest_trains(model):
    frozen = [layer.name for layer in model.layers if layer.weights and not layer.trainable]
    assert sorted(frozen) == ["thermal_compact_preprocess", "visual_compact_preprocess"]
    assert len(model.trainable_weights) > 0


def test_save_and_load_round_trip(tmp_path):
    model = build_compact_segmenter(widths=(8, 16, 32))
    # move the batch-norm statistics off their initial values so the round trip checks them
    model.compile(optimizer="adam", loss="binary_crossentropy")
    x = frames(16, 16, batch=2)
    model.fit(x, np.ones((2, 16, 16, 1), np.float32), epochs=1, verbose=0)
    path = save_model(model, tmp_path / "segmenter.keras")
    loaded = load_model(path, compile=False)
    test = frames(21, 30, seed=1)
    np.testing.assert_array_equal(model.predict(test, verbose=0), loaded.predict(test, verbose=0))


def test_gflops_meet_the_robot_budget_and_are_counted_from_the_layers():
    gflops = compact_segmenter_gflops(480, 640)
    assert gflops <= 6.0  # issue 27: <= 6 GFLOP per 640 x 480 frame pair
    assert gflops < segmenter_gflops(480, 640, encoder_blocks=3) / 30
    # widths (2, 4), one conv per level, no batch norm, on 4 x 4: counted by hand
    pixels = 4 * 4
    per_stream = 2 * pixels * (3 * 3) + 2 * pixels * 9 * 3 * 2  # preprocess 1x1, conv 3->2
    per_stream += 2 * (pixels // 4) * 2 * (9 + 4)  # separable 2->4 at stride 2
    fuse = 2 * pixels * 4 * 2 + 2 * (pixels // 4) * 8 * 4
    decoder = 2 * (pixels // 4) * 4 * 4 * 2 + 2 * pixels * 4 * (9 + 2)  # up 4->2, sep 4->2
    head = 2 * pixels * 2 * 1
    expected = 2 * per_stream + fuse + decoder + head
    counted = compact_segmenter_gflops(4, 4, widths=(2, 4), convs_per_level=1, batch_norm=False)
    assert counted == pytest.approx(expected / 1e9)


def test_gflops_need_a_static_shape():
    from deepfusenet.models.segmenter import conv_gflops

    with pytest.raises(ValueError, match="frame_shape"):
        conv_gflops(build_compact_segmenter(widths=(2, 4)))


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"widths": (16,)}, "need >= 2"),
        ({"widths": (16, 0)}, "positive"),
        ({"widths": "abc"}, "integers"),
        ({"convs_per_level": 0}, "convs_per_level"),
        ({"n_classes": 2}, "binary case"),
    ],
)
def test_bad_options_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        build_compact_segmenter(**options)


def test_it_trains_on_a_separable_toy_task():
    # vegetation = bright visual pixels: a few Adam steps must beat chance clearly
    keras.utils.set_random_seed(0)
    model = build_compact_segmenter(widths=(8, 16, 32))
    rng = np.random.default_rng(0)
    visual = rng.uniform(0, 255, (16, 16, 16, 3)).astype(np.float32)
    thermal = rng.uniform(0, 255, (16, 16, 16, 3)).astype(np.float32)
    mask = (visual[..., :1] > 127).astype(np.float32)
    model.compile(optimizer=keras.optimizers.Adam(1e-2), loss="binary_crossentropy")
    model.fit({"visual": visual, "thermal": thermal}, mask, epochs=30, batch_size=8, verbose=0)
    pred = model.predict({"visual": visual, "thermal": thermal}, verbose=0) > 0.5
    assert np.mean(pred == (mask > 0.5)) > 0.9
