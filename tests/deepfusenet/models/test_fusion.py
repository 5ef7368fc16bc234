"""DeepFuseNet: two streams merged; named raw inputs; saves and loads; streams frozen."""

from __future__ import annotations

import numpy as np
import pytest

from deepfusenet.models.backbone import build_conv_base, freeze_lower_layers
from deepfusenet.models.finetune import build_stream_model, conv_base_of
from deepfusenet.models.fusion import (
    build_deepfusenet,
    build_fusion_head,
    stream_embedding,
    stream_embedding_name,
)
from deepfusenet.models.model_io import load_model, save_model, saved_layer

SIZE = 32


def streams():
    models = {}
    for name in ("visual", "thermal"):
        base = build_conv_base("vgg16", name, SIZE)
        freeze_lower_layers(base, "vgg16")
        models[name] = build_stream_model(base, name, 4)
    return models


def test_deepfusenet_inputs_outputs_and_round_trip(tmp_path):
    models = streams()
    head = build_fusion_head(4)
    model = build_deepfusenet(models["visual"], models["thermal"], head)
    assert sorted(t.name for t in model.inputs) == ["thermal", "visual"]
    assert all(tuple(t.shape) == (None, SIZE, SIZE, 3) for t in model.inputs)
    assert model.output.shape[1:] == (4,)
    # only the fusion head trains
    assert {w.path.split("/")[0] for w in model.trainable_weights} == {"fusion_fc1", "predictions"}
    rng = np.random.default_rng(0)
    pair = {k: rng.uniform(0, 255, (2, SIZE, SIZE, 3)).astype(np.float32) for k in models}
    probabilities = np.asarray(model(pair))
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0, atol=1e-5)
    # the merged model computes the head on the two stream embeddings
    embeddings = {
        f"{k}_embedding": np.asarray(stream_embedding(models[k], k)(pair[k])) for k in models
    }
    np.testing.assert_allclose(np.asarray(head(embeddings)), probabilities, atol=1e-5)
    loaded = load_model(save_model(model, tmp_path / "deepfusenet.keras"))
    np.testing.assert_allclose(np.asarray(loaded(pair)), probabilities, atol=1e-6)
    assert conv_base_of(saved_layer(loaded, stream_embedding_name("visual"))).name == "visual_vgg16"


def test_load_model_refusals(tmp_path):
    with pytest.raises(ValueError, match="expected a .keras file"):
        load_model(tmp_path / "model.h5")
    with pytest.raises(ValueError, match="does not exist"):
        load_model(tmp_path / "missing.keras")


def test_a14_probability_fusion_concatenates_the_streams_softmax(tmp_path):
    from deepfusenet.models.fusion import build_probability_fusion_head, fusion_level

    models = streams()
    head = build_probability_fusion_head(4)
    assert (
        fusion_level(head) == "probabilities" and fusion_level(build_fusion_head(4)) == "features"
    )
    # A.14: Concatenate()([model1.output, model2.output]) -> Dense(K, relu) -> Dense(K, softmax)
    assert [layer.name for layer in head.layers[2:]] == [
        "fusion_concat",
        "fusion_fc1",
        "predictions",
    ]
    assert saved_layer(head, "fusion_concat").output.shape == (None, 8)
    assert saved_layer(head, "fusion_fc1").units == 4
    model = build_deepfusenet(models["visual"], models["thermal"], head)
    assert {w.path.split("/")[0] for w in model.trainable_weights} == {"fusion_fc1", "predictions"}
    rng = np.random.default_rng(0)
    pair = {k: rng.uniform(0, 255, (2, SIZE, SIZE, 3)).astype(np.float32) for k in models}
    reloaded = load_model(save_model(model, tmp_path / "dfn.keras"))
    np.testing.assert_allclose(reloaded.predict(pair, verbose=0), model.predict(pair, verbose=0),
                               rtol=1e-5, atol=1e-6)  # fmt: skip


@pytest.mark.parametrize("level", ["features", "probabilities"])
def test_joint_trainer_trains_block5_and_copies_it_back_into_the_streams(tmp_path, level):
    from deepfusenet.models.backbone import split_at_freeze_boundary
    from deepfusenet.models.fusion import (
        build_joint_trainer,
        build_probability_fusion_head,
        copy_joint_weights,
    )

    models = streams()
    blocks = {s: split_at_freeze_boundary(conv_base_of(m), "vgg16")[1] for s, m in models.items()}
    head = build_probability_fusion_head(4) if level == "probabilities" else build_fusion_head(4)
    joint = build_joint_trainer(blocks, models, head)
    trainable = {w.path.split("/")[0] for w in joint.trainable_weights}
    assert {"block5_conv3", "visual_fc1", "thermal_fc1", "fusion_fc1"} <= trainable
    assert "block4_conv3" not in trainable
    # a reloaded joint trainer (a resumed fit) is copied back by name
    reloaded = load_model(save_model(joint, tmp_path / "joint.keras"), compile=False)
    block = saved_layer(reloaded, "visual_vgg16_last_block")
    kernel = saved_layer(block, "block5_conv3")
    kernel.set_weights([w + 1.0 for w in kernel.get_weights()])
    fused = copy_joint_weights(reloaded, models, {s: f"{s}_vgg16" for s in models})
    target = saved_layer(conv_base_of(models["visual"]), "block5_conv3")
    np.testing.assert_array_equal(target.get_weights()[0], kernel.get_weights()[0])
    assert fused.name == "fusion_head"


def test_fusion_head_can_start_as_the_product_of_the_streams_softmax():
    from deepfusenet.models.bottleneck import Head
    from deepfusenet.models.fusion import init_fusion_from_streams, stream_embedding

    models = streams()
    head = build_fusion_head(4)
    init_fusion_from_streams(head, models)
    rng = np.random.default_rng(3)
    pair = {k: rng.uniform(0, 255, (3, SIZE, SIZE, 3)).astype(np.float32) for k in models}
    logits = 0.0
    embeddings = {}
    for stream, model in models.items():
        embeddings[f"{stream}_embedding"] = stream_embedding(model, stream).predict(
            pair[stream], verbose=0
        )
        kernel, bias = Head.of(model, stream).predictions.get_weights()
        logits = logits + embeddings[f"{stream}_embedding"] @ kernel + bias
    expected = np.exp(logits - logits.max(axis=1, keepdims=True))
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(head.predict(embeddings, verbose=0), expected, atol=1e-5)
