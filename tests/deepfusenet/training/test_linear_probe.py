"""The linear probe on synthetic features whose right answer is known: separable, shuffled, pooled."""

from __future__ import annotations

import numpy as np
import pytest

from deepfusenet.training.linear_probe import (
    C_GRID,
    DEFAULT_C,
    PROBES,
    SAFE_CODES,
    SAFE_CODES_NOTE,
    fit_linear_probe,
    fit_probe_weights,
    global_average_pool,
    linear_probes,
    probe_of_stage,
    stage_probe_text,
    summary_lines,
)

CLASSES = ["crop", "non_vegetation", "weed"]
VEGETATION = ["crop", "weed"]


def clusters(n_per_class: int, width: int, spread: float, seed: int):
    """Gaussian clusters around 3 well-separated means: (3 n, width) features, (3 n,) labels."""
    rng = np.random.default_rng(seed)
    means = np.zeros((3, width))
    means[np.arange(3), np.arange(3)] = 10.0
    labels = np.repeat(np.arange(3), n_per_class)
    return means[labels] + spread * rng.standard_normal((len(labels), width)), labels


def test_separable_features_reach_full_accuracy():
    train, val, test = (clusters(20, 16, 1.0, seed) for seed in (0, 1, 2))
    result = fit_linear_probe(train, test, CLASSES, VEGETATION, val=val)
    assert result["accuracy"] == 1.0
    assert (result["vegetation_tpr"], result["vegetation_fpr"]) == (1.0, 0.0)
    assert result["C"] in C_GRID and result["val_accuracy"] == 1.0
    assert set(result["val_accuracy_by_c"]) == {repr(c) for c in C_GRID}
    assert result["converged"] and result["n_features"] == 16 and result["n_train"] == 60
    assert np.trace(result["confusion_matrix"]) == 60


def test_shuffled_labels_give_chance_accuracy():
    rng = np.random.default_rng(3)
    train, val, test = (clusters(100, 32, 1.0, seed) for seed in (4, 5, 6))
    shuffled = [(x, rng.permutation(y)) for x, y in (train, val, test)]
    result = fit_linear_probe(shuffled[0], shuffled[2], CLASSES, VEGETATION, val=shuffled[1])
    # 300 test images, chance 1/3: a 4.5-sigma band (sigma = 0.027)
    assert abs(result["accuracy"] - 1 / 3) < 0.12


def test_c_is_chosen_on_validation_not_test():
    """Training labels hold noise that only strong regularisation ignores; val says so."""
    rng = np.random.default_rng(7)
    x, y = clusters(40, 64, 3.0, 8)
    noisy = y.copy()
    flip = rng.choice(len(y), size=len(y) // 3, replace=False)
    noisy[flip] = rng.integers(0, 3, size=len(flip))
    val, test = clusters(40, 64, 3.0, 9), clusters(40, 64, 3.0, 10)
    chosen = fit_linear_probe((x, noisy), test, CLASSES, VEGETATION, val=val)
    scores = chosen["val_accuracy_by_c"]
    assert chosen["val_accuracy"] == max(scores.values())
    assert chosen["C"] == min(float(c) for c, s in scores.items() if s == max(scores.values()))
    # the test split never selects C: relabelling test changes accuracy, not the choice
    flipped = fit_linear_probe(
        (x, noisy), (test[0], (test[1] + 1) % 3), CLASSES, VEGETATION, val=val
    )
    assert flipped["C"] == chosen["C"] and flipped["accuracy"] < chosen["accuracy"]


def test_the_refitted_weights_are_the_chosen_probe():
    """fit_probe_weights at the chosen C gives the probe's own test predictions."""
    (train, y_train), (val, y_val), (test, y_test) = (
        clusters(20, 8, spread, seed) for spread, seed in ((6.0, 0), (6.0, 1), (6.0, 2))
    )
    result = fit_linear_probe((train, y_train), (test, y_test), CLASSES, VEGETATION,
                              val=(val, y_val))  # fmt: skip
    weights = fit_probe_weights((train, y_train), result["C"], len(CLASSES))
    predicted = weights.probabilities(test).argmax(axis=1)
    confusion = np.zeros((3, 3), int)
    np.add.at(confusion, (y_test, predicted), 1)
    assert confusion.tolist() == result["confusion_matrix"]
    assert 0.4 < result["accuracy"] < 1.0  # overlapping clusters: a real choice of C


def test_without_validation_the_fixed_c_is_said():
    train, test = clusters(10, 8, 1.0, 0), clusters(10, 8, 1.0, 1)
    result = fit_linear_probe(train, test, CLASSES, VEGETATION)
    assert result["C"] == DEFAULT_C and result["val_accuracy"] is None
    assert "no validation split" in result["c_selection"]


def test_global_average_pool_means_the_spatial_axes():
    features = np.arange(2 * 3 * 3 * 4, dtype=np.float32).reshape(2, 3, 3, 4)
    pooled = global_average_pool(features)
    assert pooled.shape == (2, 4)
    np.testing.assert_allclose(pooled, features.mean(axis=(1, 2)))
    np.testing.assert_array_equal(global_average_pool(pooled), pooled)
    with pytest.raises(ValueError, match="channels last"):
        global_average_pool(np.zeros(3))


def test_linear_probes_pool_each_stream_and_concatenate():
    """Visual carries the classes, thermal is noise: visual and concatenated win, thermal ~chance."""
    rng = np.random.default_rng(11)
    features, labels = {"visual": {}, "thermal": {}}, {}
    for seed, split in enumerate(("train", "val", "test")):
        x, y = clusters(30, 8, 1.0, seed)
        features["visual"][split] = np.broadcast_to(x[:, None, None, :], (90, 2, 2, 8)).copy()
        features["thermal"][split] = rng.standard_normal((90, 2, 2, 8))
        labels[split] = y
    result = linear_probes(features, labels, CLASSES, VEGETATION)
    assert set(PROBES) <= set(result) and result["c_grid"] == list(C_GRID)
    assert result["visual"]["accuracy"] == 1.0
    assert result["concatenated"]["accuracy"] > 0.9
    assert result["concatenated"]["n_features"] == 16
    assert result["thermal"]["accuracy"] < 0.6


@pytest.mark.parametrize(
    "train, message",
    [
        ((np.zeros((4, 3)), np.zeros(3, dtype=int)), "same N"),
        ((np.full((4, 3), np.nan), np.array([0, 1, 0, 1])), "NaN"),
        ((np.zeros((4, 3)), np.array([0, 1, 0, 5])), "outside 0..2"),
        ((np.zeros((4, 3)), np.zeros(4, dtype=int)), "fewer than 2 classes"),
    ],
)
def test_bad_input_is_refused(train, message):
    test = (np.zeros((2, 3)), np.array([0, 1]))
    with pytest.raises(ValueError, match=message):
        fit_linear_probe(train, test, CLASSES, VEGETATION)


def test_missing_split_is_refused():
    with pytest.raises(ValueError, match="train and test"):
        linear_probes({"visual": {}, "thermal": {}}, {"train": np.zeros(2)}, CLASSES, VEGETATION)


def test_stage_names_map_to_their_probe_and_the_summary_shows_the_margin():
    assert [probe_of_stage(n) for n in ("bottleneck_visual", "finetune_thermal", "safe_cnn")] == [
        "visual",
        "thermal",
        "concatenated",
    ]
    probe = {"accuracy": 0.5, "vegetation_tpr": 1.0, "vegetation_fpr": 0.0, "C": 0.1}
    metrics = {
        "linear_probe": {name: probe for name in PROBES},
        "bottleneck_visual": {"accuracy": 0.75},
        "autoencoder_visual": {"reconstruction_mse": 1.0},
    }
    lines = summary_lines(metrics)
    assert len(lines) == 4
    assert (
        "bottleneck_visual: test accuracy 0.750 vs linear probe visual 0.500 (+0.250)" in lines[3]
    )
    assert summary_lines({"bottleneck_visual": {"accuracy": 0.75}}) == []


def test_safe_cnn_is_compared_with_its_codes_probe_first_and_the_conv_base_probe_beside():
    def probe(accuracy):
        return {"accuracy": accuracy, "vegetation_tpr": 1.0, "vegetation_fpr": 0.0, "C": 0.1}

    probes = {name: probe(0.5) for name in PROBES}
    probes[SAFE_CODES] = {name: probe(0.625) for name in PROBES}
    metrics = {"linear_probe": probes, "safe_cnn": {"accuracy": 0.75}}
    lines = summary_lines(metrics)
    assert len(lines) == 7  # 3 conv-base probes, 3 code probes, safe_cnn
    assert "  linear probe safe_codes concatenated 0.625 " in lines[5]
    assert lines[6] == (
        "  safe_cnn: test accuracy 0.750 vs linear probe safe_codes concatenated 0.625 "
        "(+0.125), vs linear probe conv_base concatenated 0.500 (+0.250)"
    )
    beside = stage_probe_text(probes, "safe_cnn")
    assert beside.startswith("linear probe safe_codes concatenated 0.625 (TPR 1.000")
    assert "; linear probe conv_base concatenated 0.500 " in beside
    # before the autoencoder stage has fitted the code probes: the conv base's alone, named so
    del probes[SAFE_CODES]
    assert summary_lines(metrics)[-1] == (
        "  safe_cnn: test accuracy 0.750 vs linear probe conv_base concatenated 0.500 (+0.250)"
    )
    assert stage_probe_text(probes, "bottleneck_visual").startswith("linear probe visual 0.500")


@pytest.fixture(scope="module")
def tiny_sample(tmp_path_factory):
    from plants18.generate import generate_sample

    root = tmp_path_factory.mktemp("data") / "plants18"
    return generate_sample(root, patch_size=32, train=2, val=1, test=1, n_scenes=0, n_donuts=0)


def tiny_run(data, out, lines, weights="none"):
    from deepfusenet.training.trainer import TrainConfig, run_training

    config = TrainConfig(
        data=str(data),
        out=str(out),
        stages=["bottleneck"],
        epochs={"bottleneck": 2},
        batch_size=8,
        image_size=32,
        weights=str(weights),
        verbose=0,
    )
    return run_training(config, log=lines.append)


def test_every_run_records_the_probe_and_prints_it_beside_the_stage(tiny_sample, tmp_path):
    import json

    lines: list[str] = []
    tiny_run(tiny_sample, tmp_path / "run", lines)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    probes = metrics["linear_probe"]
    assert probes["weights"] == "none" and probes["c_grid"] == list(C_GRID)
    for probe, width in zip(PROBES, (512, 512, 1024), strict=True):
        result = probes[probe]
        assert 0.0 <= result["accuracy"] <= 1.0 and result["C"] in C_GRID
        assert result["n_features"] == width and result["n_train"] == 8  # 2 pairs x 4 classes
        assert np.sum(result["confusion_matrix"]) == 4  # 1 test pair per class
        # 3 vegetation classes of 4 (grass, trees, vegetation): rates are ratios of 3 and of 1
        assert result["vegetation_tpr"] * 3 == pytest.approx(round(result["vegetation_tpr"] * 3))
        assert result["vegetation_fpr"] in (0.0, 1.0)
    timing = json.loads((tmp_path / "run" / "timing.json").read_text())
    # the probe's time is in timing.json, not in metrics.json (equal runs give equal metrics)
    assert "seconds" not in probes and 0 < timing["linear_probe"] < timing["total_seconds"]
    text = "\n".join(lines)
    assert "  linear probe concatenated " in text
    stage_line = next(line for line in lines if line.startswith("  bottleneck_visual: test"))
    assert "; linear probe visual " in stage_line
    assert "bottleneck_thermal: test accuracy" in text and "vs linear probe thermal" in text


def test_the_probe_leaves_the_stages_as_they_were(tiny_sample, tmp_path, monkeypatch):
    """The seeds are set again after the probe: the bottleneck stage trains as without it.

    A weights file, not ``none``: random bases are re-seeded per stream anyway, so only loaded
    weights leave the top models' initialisation to the run's random state.
    """
    import json

    from deepfusenet.models.backbone import build_conv_base
    from deepfusenet.training.trainer import Training

    weights = tmp_path / "base.weights.h5"
    build_conv_base("vgg16", "visual", 32, weights="none").save_weights(weights)
    tiny_run(tiny_sample, tmp_path / "with", [], weights)
    monkeypatch.setattr(Training, "linear_probe", lambda self: None)
    tiny_run(tiny_sample, tmp_path / "without", [], weights)
    histories = [
        json.loads((tmp_path / n / "history.json").read_text()) for n in ("with", "without")
    ]
    assert histories[0] == histories[1]
    assert "linear_probe" not in json.loads((tmp_path / "without" / "metrics.json").read_text())


def test_the_autoencoder_stage_probes_the_encoders_own_pooled_codes(tiny_sample, tmp_path):
    """``linear_probe["safe_codes"]``: the probes refitted on the saved encoders' codes agree."""
    import json

    from deepfusenet.data.dataset import discover
    from deepfusenet.data.pipeline import load_pair_arrays
    from deepfusenet.models.autoencoder import encoder_from_autoencoder
    from deepfusenet.models.model_io import load_model
    from deepfusenet.training.trainer import TrainConfig, run_training

    out = tmp_path / "run"
    lines: list[str] = []
    config = TrainConfig(
        data=str(tiny_sample),
        out=str(out),
        stages=["autoencoder"],
        epochs={"autoencoder": 2, "safe_cnn": 1},
        batch_size=8,
        image_size=32,
        weights="none",
        verbose=0,
    )
    run_training(config, log=lines.append)
    metrics = json.loads((out / "metrics.json").read_text())
    codes = metrics["linear_probe"][SAFE_CODES]
    assert codes["features"] == SAFE_CODES_NOTE and codes["weights"] == "none"
    assert codes["c_grid"] == list(C_GRID)
    for probe, width in zip(PROBES, (16, 16, 32), strict=True):  # 16 code channels per stream
        result = codes[probe]
        assert 0.0 <= result["accuracy"] <= 1.0 and result["C"] in C_GRID
        assert result["n_features"] == width and result["n_train"] == 8
        assert np.sum(result["confusion_matrix"]) == 4
    # the conv base's probes stay beside them, 512 pooled VGG16 channels per stream
    assert metrics["linear_probe"]["concatenated"]["n_features"] == 1024

    dataset = discover(str(tiny_sample))
    pooled, labels = {}, {}
    for split in ("train", "val", "test"):
        *images, labels[split] = load_pair_arrays(dataset.splits[split], 32)
        for index, stream in enumerate(("visual", "thermal")):
            encoder = encoder_from_autoencoder(
                load_model(out / f"autoencoder_{stream}.keras"), stream
            )
            pooled.setdefault(stream, {})[split] = encoder.predict(
                images[index], batch_size=8, verbose=0
            )
    run = json.loads((out / "run.json").read_text())
    refitted = linear_probes(pooled, labels, run["classes"], run["vegetation_classes"])
    for probe in PROBES:
        assert refitted[probe]["accuracy"] == codes[probe]["accuracy"]
        assert refitted[probe]["val_accuracy_by_c"] == codes[probe]["val_accuracy_by_c"]

    stage_line = next(line for line in lines if line.startswith("  safe_cnn: test accuracy"))
    assert "; linear probe safe_codes concatenated " in stage_line
    assert "; linear probe conv_base concatenated " in stage_line
    summary = lines[lines.index(stage_line) + 1 :]
    assert any(line.startswith("  linear probe safe_codes thermal ") for line in summary)
    safe_summary = next(line for line in summary if line.startswith("  safe_cnn: test accuracy"))
    assert "vs linear probe safe_codes concatenated" in safe_summary
    assert "vs linear probe conv_base concatenated" in safe_summary
    timing = json.loads((out / "timing.json").read_text())
    assert 0 < timing["linear_probe_safe_codes"] < timing["autoencoder"]
