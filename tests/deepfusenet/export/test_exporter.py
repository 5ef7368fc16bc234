"""The export orchestration's small parts: verification pairs, run.json, dataset root."""

from __future__ import annotations

import json

import pytest

from deepfusenet.export import exporter
from deepfusenet.training.run_info import RunInfo, RunInfoError

RUN = {"classes": ["non_vegetation", "vegetation"], "vegetation_classes": ["vegetation"]}


def test_verification_pairs_cover_every_class():
    pairs = [f"{name}{i}" for name in "abcd" for i in range(5)]
    picked = exporter.spread(pairs, 4)
    assert sorted({p[0] for p in picked}) == list("abcd") and len(set(picked)) == 4
    assert exporter.spread(pairs[:3], 4) == pairs[:3]


def test_run_json_beside_the_model_or_given(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps({**RUN, "image_size": 32}))
    run, path = exporter.load_run(tmp_path / "deepfusenet.keras", None)
    assert path == tmp_path / "run.json" and run.image_size == 32
    with pytest.raises(RunInfoError, match=r"other\.json not found: .*pass --run-json"):
        exporter.load_run(tmp_path / "deepfusenet.keras", tmp_path / "other.json")


def test_dataset_root_resolves_relative_to_the_run_folder(tmp_path):
    (tmp_path / "run" / "plants").mkdir(parents=True)
    run_path = tmp_path / "run" / "run.json"
    relative = RunInfo.from_dict({**RUN, "image_size": 8, "data": "plants"})
    assert exporter.dataset_root(relative, run_path, None) == tmp_path / "run" / "plants"
    assert exporter.dataset_root(relative, run_path, tmp_path / "x") == tmp_path / "x"
    assert (
        exporter.dataset_root(RunInfo.from_dict({**RUN, "image_size": 8}), run_path, None) is None
    )


def test_options_default_to_the_documented_values(tmp_path):
    options = exporter.ExportOptions(model=tmp_path / "m.keras", out=tmp_path / "m.onnx")
    assert (options.tolerance, options.min_agreement) == (1e-4, 0.99)
    assert (options.verify_pairs, options.calibration_pairs, options.speed_batch) == (32, 32, 8)
