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
