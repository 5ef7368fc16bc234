"""Fine-tuning: the cached-prefix trainer computes the stream model, weights go back by name."""

from __future__ import annotations

import keras
import numpy as np
import pytest

from deepfusenet.models.backbone import (
    build_conv_base,
    caffe_preprocess_layer,
    freeze_lower_layers,
    split_at_freeze_boundary,
)
from deepfusenet.models.bottleneck import Head, build_top_model, copy_head_weights
from deepfusenet.models.finetune import (
    build_stream_model,
    build_trainer,
    compile_trainer,
    conv_base_of,
    copy_trainer_weights,
    learning_rate_schedule,
)
from deepfusenet.models.model_io import load_model, save_model, saved_layer

SIZE = 32


def stream(stream_name="visual"):
    base = build_conv_base("vgg16", stream_name, SIZE)
    freeze_lower_layers(base, "vgg16")
    prefix, last_block = split_at_freeze_boundary(base, "vgg16")
    model = build_stream_model(base, stream_name, 3)
    return model, prefix, last_block


def test_stream_model_names_and_trainable_parts():
    model, _, _ = stream("thermal")
    assert model.input.name == "thermal" and model.output.shape[1:] == (3,)
    trainable = {w.path.split("/")[0] for w in model.trainable_weights}
    assert trainable == {
        "block5_conv1",
        "block5_conv2",
        "block5_conv3",
        "thermal_fc1",
        "thermal_predictions",
    }


def test_trainer_on_boundary_features_equals_stream_model_and_copies_back(tmp_path):
    model, prefix, last_block = stream()
    top = build_top_model(last_block.output.shape[1:], 3, "visual")
    copy_head_weights(top, model, "visual")
    np.testing.assert_array_equal(
        Head.of(model, "visual").fc1.get_weights()[0], Head.of(top, "visual").fc1.get_weights()[0]
    )
    trainer = compile_trainer(build_trainer(last_block, model, "visual"))
    x = np.random.default_rng(0).uniform(0, 255, (4, SIZE, SIZE, 3)).astype(np.float32)
    boundary = np.asarray(prefix(caffe_preprocess_layer("p")(x)))
    np.testing.assert_allclose(np.asarray(trainer(boundary)), np.asarray(model(x)), atol=1e-5)
    trainer.fit(boundary, np.array([0, 1, 2, 0]), epochs=1, verbose=0)
    path = save_model(trainer, tmp_path / "trainer.keras")
    reloaded = load_model(path)  # as after a resume: a separate copy of the weights
    # forget what was trained
    for layer in (
        saved_layer(conv_base_of(model), "block5_conv3"),
        Head.of(model, "visual").predictions,
    ):
        layer.set_weights([np.zeros_like(w) for w in layer.get_weights()])
    assert not np.allclose(np.asarray(model(x)), np.asarray(reloaded(boundary)), atol=1e-3)
    copy_trainer_weights(reloaded, model, "visual")
    np.testing.assert_allclose(np.asarray(model(x)), np.asarray(reloaded(boundary)), atol=1e-5)


def test_learning_rate_schedule_lowers_after_half():
    schedule = learning_rate_schedule(5)
    assert [schedule(e) for e in range(5)] == pytest.approx([5e-4] * 3 + [5e-5] * 2)


def test_trainer_optimizer_is_sgd_momentum_half():
    model, _, last_block = stream()
    trainer = compile_trainer(build_trainer(last_block, model, "visual"))
    assert isinstance(trainer.optimizer, keras.optimizers.SGD)
    assert trainer.optimizer.momentum == 0.5
    assert float(trainer.optimizer.learning_rate) == pytest.approx(5e-4)
