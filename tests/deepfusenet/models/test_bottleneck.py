"""A.11: the feature extractor takes raw pixels; the top model's layers and shapes."""

from __future__ import annotations

import keras
import numpy as np

from deepfusenet.models.backbone import build_conv_base
from deepfusenet.models.bottleneck import (
    Head,
    build_feature_extractor,
    build_top_model,
    compile_top_model,
    compute_features,
)


def test_extractor_applies_caffe_preprocessing_inside():
    base = build_conv_base("vgg16", "thermal", 32)
    extractor = build_feature_extractor(base, "thermal")
    raw = np.random.default_rng(0).uniform(0, 255, (3, 32, 32, 3)).astype(np.float32)
    features = compute_features(extractor, raw, batch_size=2)
    expected = np.asarray(base(keras.applications.vgg16.preprocess_input(raw.copy())))
    assert features.dtype == np.float32 and features.shape == (3, 1, 1, 512)
    np.testing.assert_allclose(features, expected, rtol=1e-4, atol=1e-4)


def test_top_model_layers():
    model = compile_top_model(build_top_model((7, 7, 512), 4, "visual"))
    assert [layer.name for layer in model.layers] == [
        "visual_features", "visual_flatten", "visual_fc1", "visual_dropout", "visual_predictions",
    ]  # fmt: skip
    head = Head.of(model, "visual")
    assert head.fc1.units == 256
    assert head.dropout.rate == 0.5
    assert head.predictions.dtype_policy.name == "float32"
    assert model.output.shape[1:] == (4,)


def test_gap_head_with_feature_norm_standardises_channels_and_is_found_again(tmp_path):
    from deepfusenet.models.bottleneck import Head, classifier_targets, set_feature_norm
    from deepfusenet.models.model_io import load_model, save_model

    features = np.random.default_rng(1).normal(300.0, 40.0, (8, 2, 2, 4)).astype(np.float32)
    model = build_top_model((2, 2, 4), 3, "visual", pooling="gap", feature_norm=True)
    set_feature_norm(model, "visual", features)
    head = Head.of(model, "visual")
    assert head.pooling == "gap" and head.norm.name == "visual_feature_norm"
    normalised = np.asarray(head.norm(features, training=True))  # frozen: training changes nothing
    np.testing.assert_allclose(normalised.reshape(-1, 4).mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(normalised.reshape(-1, 4).std(axis=0), 1.0, atol=1e-2)
    reloaded = load_model(save_model(model, tmp_path / "top.keras"))
    assert Head.of(reloaded, "visual").pooling == "gap"
    np.testing.assert_allclose(reloaded.predict(features, verbose=0),
                               model.predict(features, verbose=0), rtol=1e-5)  # fmt: skip
    assert classifier_targets(np.array([2]), 3, 0.0).tolist() == [2]
    assert classifier_targets(np.array([2]), 3, 0.1).tolist() == [[0.0, 0.0, 1.0]]
