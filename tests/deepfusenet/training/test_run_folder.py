"""Run folder bookkeeping: atomic JSON (NaN -> null), stage state, checkpoint clean-up, plots."""

from __future__ import annotations

import json
import math

import numpy as np

from deepfusenet.training.plots import plot_confusion, plot_training_curves
from deepfusenet.training.run_folder import RunFolder, json_safe, read_json, write_json


def test_json_written_atomically_with_nan_as_null(tmp_path):
    path = write_json(
        tmp_path / "m.json", {"a": math.nan, "b": np.float32(0.5), "c": [np.int64(2)]}
    )
    assert json.loads(path.read_text()) == {"a": None, "b": 0.5, "c": [2]}
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]
    assert read_json(tmp_path / "missing.json", {"x": 1}) == {"x": 1}


def test_json_safe_arrays_paths_keys_and_nan_as_text(tmp_path):
    value = {1: np.array([[1.0, np.inf]]), "p": tmp_path, "b": np.bool_(True), "t": (np.nan,)}
    assert json_safe(value) == {"1": [[1.0, None]], "p": str(tmp_path), "b": True, "t": [None]}
    text = json_safe([np.float32(-np.inf), math.nan, np.array([np.inf])], nan_as_text=True)
    assert text == ["-inf", "nan", ["inf"]]


def test_stage_state_and_checkpoint_removal(tmp_path):
    run = RunFolder(tmp_path)
    assert not run.stage_done("bottleneck")
    run.mark_stage_done("bottleneck")
    run.mark_stage_done("bottleneck")
    assert run.state() == {"completed_stages": ["bottleneck"]}
    run.checkpoints.mkdir()
    for name in ("a-epoch3.keras", "a.json", "b-epoch1.keras"):
        (run.checkpoints / name).write_text("x")
    run.remove_checkpoints(["a"])
    assert [p.name for p in run.checkpoints.iterdir()] == ["b-epoch1.keras"]


def test_plots_are_png_files(tmp_path):
    history = {"loss": [1.0, 0.5], "val_loss": [1.1, 0.7], "accuracy": [0.4, 0.8]}
    curves = plot_training_curves(history, tmp_path / "p" / "curves.png", "stage")
    confusion = plot_confusion([[3, 1], [0, 4]], ["a", "b"], tmp_path / "p" / "cm.png", "cm")
    for path in (curves, confusion):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["cm.png", "curves.png"]
