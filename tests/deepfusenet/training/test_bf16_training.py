"""``--precision bf16``: the fine-tune trainer really computes in bfloat16 and still learns."""

from __future__ import annotations

import keras
import numpy as np
import pytest
import tensorflow as tf

from deepfusenet.models.backbone import (
    build_conv_base,
    caffe_preprocess_layer,
    freeze_lower_layers,
    split_at_freeze_boundary,
)
from deepfusenet.models.finetune import build_stream_model, build_trainer, compile_trainer
from deepfusenet.models.model_io import saved_layer
from deepfusenet.training.trainer import configure_precision

SIZE = 32


@pytest.fixture
def bf16_policy():
    """The global policy train.py sets for ``--precision bf16``, restored afterwards."""
    previous = keras.mixed_precision.dtype_policy()
    configure_precision("bf16")
    yield
    keras.mixed_precision.set_dtype_policy(previous)


def labelled_boundary_features(prefix: keras.Model, n: int = 16):
    """Freeze-boundary features of two visibly different classes (dark vs bright images)."""
    rng = np.random.default_rng(0)
    labels = np.arange(n) % 2
    images = rng.uniform(0, 80, (n, SIZE, SIZE, 3)) + 150 * labels[:, None, None, None]
    images = images.astype(np.float32)
    features = prefix(caffe_preprocess_layer("p")(images))
    return np.asarray(tf.cast(features, tf.float32)), labels


def test_bf16_finetune_steps_compute_in_bfloat16_and_reduce_the_loss(bf16_policy):
    keras.utils.set_random_seed(0)
    base = build_conv_base("vgg16", "visual", SIZE)
    freeze_lower_layers(base, "vgg16")
    prefix, last_block = split_at_freeze_boundary(base, "vgg16")
    model = build_stream_model(base, "visual", 2)
    trainer = compile_trainer(build_trainer(last_block, model, "visual"), learning_rate=1e-2)

    conv = saved_layer(base, "block5_conv1")
    assert conv.compute_dtype == "bfloat16" and conv.variable_dtype == "float32"
    assert saved_layer(model, "visual_caffe_preprocess").compute_dtype == "float32"  # exact mean
    assert saved_layer(model, "visual_predictions").compute_dtype == "float32"  # softmax range
    features, labels = labelled_boundary_features(prefix)
    probe = keras.Model(base.input, conv.output)
    pixels = np.zeros((1, SIZE, SIZE, 3), np.float32)
    assert probe(pixels).dtype == "bfloat16"  # the activations themselves, not only a label
    assert trainer(features[:2]).dtype == "float32"

    before = [np.array(w) for w in trainer.trainable_weights]
    history = trainer.fit(features, labels, batch_size=8, epochs=4, shuffle=False, verbose=0)
    losses = history.history["loss"]
    assert np.all(np.isfinite(losses)), losses
    assert losses[-1] < 0.8 * losses[0], losses
    after = trainer.trainable_weights
    assert all(w.dtype == "float32" for w in after)  # master weights stay float32
    moved = [np.abs(np.array(a) - b).max() for a, b in zip(after, before, strict=True)]
    assert min(moved) > 0, moved  # every trainable layer was updated, the last block included
