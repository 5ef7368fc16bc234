"""The linear probe on synthetic features whose right answer is known: separable, shuffled, pooled."""

from __future__ import annotations

import numpy as np
import pytest

from deepfusenet.training.linear_probe import (
    C_GRID,
    DEFAULT_C,
    PROBES,
    fit_linear_probe,
    global_average_pool,
    linear_probes,
    probe_of_stage,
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
    assert timing["linear_probe"] == pytest.approx(probes["seconds"]) and timing["linear_probe"] > 0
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
