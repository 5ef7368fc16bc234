"""Conv bases: names, freezing, in-model caffe preprocessing, weights loading and refusals."""

from __future__ import annotations

import keras
import numpy as np
import pytest

from deepfusenet.models import backbone
from deepfusenet.models.backbone import (
    WeightsUnavailableError,
    build_conv_base,
    caffe_preprocess_layer,
    freeze_lower_layers,
    split_at_freeze_boundary,
)
from deepfusenet.models.model_io import saved_layer

SIZE = 32


def test_caffe_preprocess_layer_equals_keras_preprocess_input():
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 255, (2, 4, 5, 3)).astype(np.float32)
    layer = caffe_preprocess_layer("visual_caffe_preprocess")
    ours = np.asarray(layer(raw))
    reference = keras.applications.vgg16.preprocess_input(raw.copy())
    np.testing.assert_allclose(ours, reference, atol=1e-4)
    assert not layer.trainable and layer.dtype_policy.name == "float32"


def test_two_streams_have_distinct_names_in_one_model():
    visual = build_conv_base("vgg16", "visual", SIZE)
    thermal = build_conv_base("vgg16", "thermal", SIZE)
    assert (visual.name, thermal.name) == ("visual_vgg16", "thermal_vgg16")
    a, b = keras.Input((SIZE, SIZE, 3), name="visual"), keras.Input((SIZE, SIZE, 3), name="thermal")
    merged = keras.Model([a, b], [visual(a), thermal(b)])
    names = [layer.name for layer in merged.layers]
    assert len(names) == len(set(names))
    assert visual.output.shape[1:] == (1, 1, 512)


def test_freezing_follows_the_thesis_lower_15_layers():
    base = build_conv_base("vgg16", "visual", SIZE)
    assert freeze_lower_layers(base, "vgg16") == 15
    frozen = [layer.name for layer in base.layers if not layer.trainable]
    assert frozen[-1] == "block4_pool" and len(frozen) == 15
    assert all(layer.name.startswith("block5") for layer in base.layers if layer.trainable)
    # only block5's 3 convs (kernel + bias) train
    assert len(base.trainable_weights) == 6


def test_split_at_freeze_boundary_composes_to_the_base():
    base = build_conv_base("vgg16", "thermal", SIZE)
    prefix, last_block = split_at_freeze_boundary(base, "vgg16")
    x = np.random.default_rng(1).normal(0, 50, (2, SIZE, SIZE, 3)).astype(np.float32)
    boundary = prefix(x)
    assert tuple(boundary.shape) == (2, 2, 2, 512)
    np.testing.assert_allclose(np.asarray(last_block(boundary)), np.asarray(base(x)), atol=1e-5)


def test_weights_file_round_trip(tmp_path):
    source = build_conv_base("vgg16", "visual", SIZE)
    path = tmp_path / "base.weights.h5"
    source.save_weights(path)
    loaded = build_conv_base("vgg16", "thermal", SIZE, weights=str(path))
    for a, b in zip(source.get_weights(), loaded.get_weights(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_weights_from_a_keras_model_copied_by_name(tmp_path):
    source = build_conv_base("vgg16", "visual", SIZE)
    path = tmp_path / "model.keras"
    source.save(path)
    loaded = build_conv_base("vgg16", "thermal", SIZE, weights=str(path))
    np.testing.assert_array_equal(
        saved_layer(loaded, "block5_conv3").get_weights()[0],
        saved_layer(source, "block5_conv3").get_weights()[0],
    )


def test_imagenet_unavailable_names_the_alternatives(monkeypatch):
    from keras.src.utils import file_utils

    def offline(*args, **kwargs):
        raise Exception("URL fetch failure on https://storage.googleapis.com/...: None -- offline")

    monkeypatch.setattr(file_utils, "get_file", offline)
    with pytest.raises(WeightsUnavailableError, match=r"--weights PATH.*--weights none") as error:
        build_conv_base("vgg16", "visual", SIZE, weights="imagenet")
    assert "shared" not in str(error.value)  # users have no ../shared beside the kit


@pytest.mark.parametrize(
    ("weights", "message"),
    [("imagenett", "expected 'imagenet', 'none'"), ("/nowhere/x.weights.h5", "does not exist")],
)
def test_bad_weights_refused(weights, message):
    with pytest.raises(ValueError, match=message):
        backbone.validate_weights(weights)


def test_bad_backbone_and_size_refused():
    with pytest.raises(ValueError, match="unknown backbone 'vgg19'"):
        build_conv_base("vgg19", "visual", SIZE)
    with pytest.raises(ValueError, match="too small"):
        build_conv_base("vgg16", "visual", 16)


def test_resnet50_splits_at_stage_4_and_composes():
    base = build_conv_base("resnet50", "visual", SIZE)
    assert base.name == "visual_resnet50"
    frozen = freeze_lower_layers(base, "resnet50")
    assert base.layers[frozen - 1].name == "conv4_block6_out"
    assert all(layer.name.startswith("conv5") for layer in base.layers[frozen:])
    prefix, last_block = split_at_freeze_boundary(base, "resnet50")
    x = np.random.default_rng(2).normal(0, 50, (1, SIZE, SIZE, 3)).astype(np.float32)
    np.testing.assert_allclose(
        np.asarray(last_block(prefix(x))), np.asarray(base(x)), rtol=1e-4, atol=1e-4
    )


def _offline(*args, **kwargs):
    raise Exception("URL fetch failure: offline")


def test_auto_weights_fall_back_to_none_when_imagenet_cannot_be_fetched(monkeypatch):
    from keras.src.utils import file_utils

    monkeypatch.setattr(file_utils, "get_file", _offline)
    choice = backbone.resolve_weights("auto", "vgg16")
    assert (choice.requested, choice.resolved) == ("auto", "none")
    assert choice.label == "none (ImageNet unavailable)" and "offline" in choice.reason
    # asked for explicitly, ImageNet still fails loudly
    with pytest.raises(WeightsUnavailableError, match="cannot be downloaded"):
        build_conv_base("vgg16", "visual", SIZE, weights="imagenet")
    with pytest.raises(ValueError, match="resolved first"):
        build_conv_base("vgg16", "visual", SIZE, weights="auto")


def test_auto_weights_take_imagenet_when_keras_can_fetch_the_file(monkeypatch, tmp_path):
    from keras.src.utils import file_utils

    # a stand-in for the cached ImageNet file: a VGG16 conv base's weights
    source = keras.applications.VGG16(include_top=False, weights=None, input_shape=(32, 32, 3))
    cached = tmp_path / "vgg16_notop.weights.h5"
    source.save_weights(cached)
    fetched = []
    monkeypatch.setattr(file_utils, "get_file", lambda *a, **k: fetched.append(a) or str(cached))
    choice = backbone.resolve_weights("auto", "vgg16")
    assert fetched and (choice.resolved, choice.label, choice.reason) == (
        "imagenet",
        "imagenet",
        None,
    )


def test_resolve_weights_passes_other_values_through(tmp_path):
    assert backbone.resolve_weights("NONE", "vgg16").label == "none"
    with pytest.raises(ValueError, match="'imagenet', 'none', 'auto'"):
        backbone.resolve_weights("imagenet21k", "vgg16")


def test_unit_scaling_is_pixels_over_255_and_a13_freezes_sixteen_layers():
    from deepfusenet.models.backbone import input_preprocess_layer

    pixels = np.random.default_rng(0).uniform(0, 255, (2, 4, 4, 3)).astype(np.float32)
    layer = input_preprocess_layer("visual", "unit")
    assert layer.name == "visual_unit_preprocess" and not layer.trainable
    np.testing.assert_allclose(np.asarray(layer(pixels)), pixels / 255.0, rtol=1e-6)
    assert input_preprocess_layer("thermal").name == "thermal_caffe_preprocess"
    with pytest.raises(ValueError, match="input scaling 'imagenet'"):
        input_preprocess_layer("visual", "imagenet")
    base = build_conv_base("vgg16", "visual", 32, weights="none")
    # A.13: for layer in model.layers[:16]: layer.trainable = False
    assert freeze_lower_layers(base, "vgg16", "block5_conv1") == 16
    assert [layer.name for layer in base.layers if layer.trainable] == [
        "block5_conv2", "block5_conv3", "block5_pool"]  # fmt: skip
    with pytest.raises(ValueError, match="'block9_conv1' is not a layer"):
        freeze_lower_layers(base, "vgg16", "block9_conv1")
