"""The kit's bottleneck heads start as the linear probe and never end below it on val (LP-FT)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from deepfusenet.training import recipe as recipes
from deepfusenet.training.probe_weights import PROBE_WEIGHTS_FILE, load_probe_weights
from deepfusenet.training.trainer import TrainConfig, Training, run_training


@pytest.fixture(scope="module")
def tiny_sample(tmp_path_factory):
    from plants18.generate import generate_sample

    root = tmp_path_factory.mktemp("data") / "plants18"
    return generate_sample(root, patch_size=32, train=3, val=2, test=2, n_scenes=0, n_donuts=0)


def kit_config(data, out, **changes) -> TrainConfig:
    return TrainConfig(data=str(data), out=str(out), stages=["bottleneck"],
                       epochs={"bottleneck": 3}, batch_size=8, image_size=32, weights="none",
                       recipe="kit", verbose=0, **changes)  # fmt: skip


def test_the_restored_kit_head_is_never_below_its_probe_on_val(tiny_sample, tmp_path):
    lines: list[str] = []
    metrics = run_training(kit_config(tiny_sample, tmp_path / "run"), log=lines.append)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["recipe"]["init_from_probe"] and run["recipe"]["bottleneck"]["initial_candidate"]
    probes = metrics["linear_probe"]
    for stream in ("visual", "thermal"):
        assert f"  bottleneck_{stream}: head started as the linear probe" in lines
        fit = metrics[f"bottleneck_{stream}"]["fit"]
        assert 0 <= fit["best_epoch"] <= 3
        # the probe's start competed as epoch 0, so the restored epoch scores at least as well
        assert fit["best_val_accuracy"] >= probes[stream]["val_accuracy"] - 1e-6
    # the coefficients are kept beside metrics.json, not in it
    assert set(load_probe_weights(tmp_path / "run" / PROBE_WEIGHTS_FILE)) == {"visual", "thermal"}
    assert not {"coef", "intercept", "mean", "std"} & set(probes["thermal"])


def test_a_head_that_cannot_improve_ends_as_the_probe_itself(tiny_sample, tmp_path, monkeypatch):
    """Learning rate 0: no epoch beats the start on val, so epoch 0 (the probe) is restored and
    the head's test predictions are the probe's (the same confusion matrix)."""
    kit = recipes.BUILT_IN["kit"]
    frozen = replace(kit, bottleneck=replace(kit.bottleneck, learning_rate=0.0))
    monkeypatch.setitem(recipes.BUILT_IN, "kit", frozen)
    metrics = run_training(kit_config(tiny_sample, tmp_path / "run"), log=lambda line: None)
    for stream in ("visual", "thermal"):
        stage, probe = metrics[f"bottleneck_{stream}"], metrics["linear_probe"][stream]
        assert stage["fit"]["best_epoch"] == 0
        assert stage["fit"]["best_val_accuracy"] == pytest.approx(probe["val_accuracy"])
        assert stage["confusion_matrix"] == probe["confusion_matrix"]
        assert stage["accuracy"] == probe["accuracy"]


def test_no_probe_init_trains_random_heads_without_an_epoch_0(tiny_sample, tmp_path):
    lines: list[str] = []
    metrics = run_training(
        kit_config(tiny_sample, tmp_path / "run", probe_init=False), log=lines.append
    )
    assert not any("head started as the linear probe" in line for line in lines)
    assert all(metrics[f"bottleneck_{s}"]["fit"]["best_epoch"] >= 1 for s in ("visual", "thermal"))
    recipe = json.loads((tmp_path / "run" / "run.json").read_text())["recipe"]
    assert not recipe["init_from_probe"] and recipe["sources"]["init_from_probe"] == "--probe-init"


def test_a_resumed_run_refits_the_probe_only_when_its_coefficients_are_missing(tiny_sample,
                                                                                tmp_path):  # fmt: skip
    out = tmp_path / "run"
    run_training(kit_config(tiny_sample, out), log=lambda line: None)
    stored = load_probe_weights(out / PROBE_WEIGHTS_FILE)
    # the bottleneck stage unfinished (a kill before its end), the probe in metrics.json
    (out / "state.json").write_text(json.dumps({"completed_stages": []}))
    resumed = Training(kit_config(tiny_sample, out, resume=True), log=lambda line: None)
    assert not resumed.probe_needed()
    for stream in ("visual", "thermal"):  # read back from the file, as fitted
        np.testing.assert_array_equal(resumed.probe_weights()[stream].coef, stored[stream].coef)
    (out / PROBE_WEIGHTS_FILE).unlink()  # a run from before the coefficients were kept
    assert Training(kit_config(tiny_sample, out, resume=True), log=print).probe_needed()
    # nothing to start from the probe: no refit
    finished = Training(kit_config(tiny_sample, out, resume=True, probe_init=False), log=print)
    assert not finished.probe_needed()
