"""The bottleneck stage's weight decay chosen on the validation split (never the test split)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import pytest

from deepfusenet.training.best_epoch import best_record_path
from deepfusenet.training.recipe import KIT
from deepfusenet.training.run_folder import write_json
from deepfusenet.training.trainer import Training


def _stub(tmp_path, scores: dict[float, tuple[float, float]]):
    """A Training stand-in whose fits record ``scores[weight_decay]`` = (val acc, val loss)."""
    fitted = []

    def fit_recipe(build_model, name, fit, x, y, validation, epochs=None):
        accuracy, loss = scores[fit.weight_decay]
        write_json(best_record_path(tmp_path, name),
                   {"epoch": 3, "val_accuracy": accuracy, "val_loss": loss})  # fmt: skip
        fitted.append((name, fit.weight_decay))
        return f"model wd {fit.weight_decay:g}", {"loss": [1.0]}, {"best_epoch": 3}

    stub = SimpleNamespace(fit_recipe=fit_recipe, run=SimpleNamespace(checkpoints=tmp_path),
                           log=lambda message: None)  # fmt: skip
    return stub, fitted


def _choose(stub, fit, validation=("x_val", "y_val")):
    return Training.fit_choosing_weight_decay(stub, None, "bottleneck_visual", fit, "x", "y",
                                              validation)  # fmt: skip


@pytest.mark.parametrize(
    "scores, chosen",
    [
        ({1e-4: (0.80, 0.5), 1e-2: (0.85, 0.6), 1.0: (0.82, 0.4)}, 1e-2),  # best accuracy
        ({1e-4: (0.85, 0.5), 1e-2: (0.85, 0.4), 1.0: (0.85, 0.45)}, 1e-2),  # tie: lower loss
        ({1e-4: (0.85, 0.5), 1e-2: (0.85, 0.5), 1.0: (0.70, 0.1)}, 1e-4),  # full tie: earlier
    ],
)
def test_the_candidate_best_on_validation_is_kept_and_every_score_recorded(tmp_path, scores,
                                                                             chosen):  # fmt: skip
    fit = replace(KIT.bottleneck, weight_decay_candidates=tuple(scores))
    stub, fitted = _stub(tmp_path, scores)
    model, history, facts, names = _choose(stub, fit)
    assert model == f"model wd {chosen:g}" and facts["weight_decay"] == chosen
    assert names == [f"bottleneck_visual_wd{i}" for i in range(3)] == [n for n, _ in fitted]
    assert [c["weight_decay"] for c in facts["weight_decay_candidates"]] == list(scores)
    assert [c["val_accuracy"] for c in facts["weight_decay_candidates"]] == [
        a for a, _ in scores.values()
    ]
    assert facts["best_epoch"] == 3


def test_one_weight_decay_or_no_validation_split_fits_once_under_the_plain_name(tmp_path):
    stub, fitted = _stub(tmp_path, {1e-4: (0.8, 0.5), 0.3: (0.8, 0.5)})
    candidates = replace(KIT.bottleneck, weight_decay_candidates=(0.3, 1e-4))
    *_, names = _choose(stub, candidates, validation=None)
    assert fitted == [("bottleneck_visual", KIT.bottleneck.weight_decay)] and names == []
    fitted.clear()
    _choose(stub, replace(KIT.bottleneck, weight_decay=0.3, weight_decay_candidates=()))
    assert fitted == [("bottleneck_visual", 0.3)]
