"""train.py --registration: the segment stage reads its scenes aligned and run.json records the warp."""

from __future__ import annotations

import json

import pytest
from test_train import SEGMENT_TINY, scene_sample  # noqa: F401 - the fixture

import train
from preprocessing.image_io import read_thermal
from tests.preprocessing.registration_cases import rig_document


def _document(shape) -> dict:
    return rig_document([[1.0, 0.0, -2.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]], shape)


@pytest.mark.slow
def test_segment_stage_records_the_registration_in_run_json(scene_sample, tmp_path):  # noqa: F811
    shape = read_thermal(next((scene_sample / "scenes" / "ir").iterdir())).shape
    document = _document(shape)
    (tmp_path / "reg.json").write_text(json.dumps(document))
    out = tmp_path / "run"
    args = ["--data", str(scene_sample), "--out", str(out), *SEGMENT_TINY]
    assert train.main([*args, "--registration", str(tmp_path / "reg.json")]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["registration"] == document
    assert json.loads((out / "args.json").read_text())["registration"] == str(tmp_path / "reg.json")
    # export carries it into the ONNX metadata; the runtime applies it without being told
    import export
    from deepfusenet.runtime.vegetation_runtime import main as runtime_main

    onnx_file = tmp_path / "m.onnx"
    assert export.main(["--model", str(out / "segmenter.keras"), "--out", str(onnx_file)]) == 0
    scenes = scene_sample / "scenes"
    argv = ["--model", str(onnx_file), "--visual", str(scenes / "visual")]
    assert runtime_main([*argv, "--thermal", str(scenes / "ir"), "--out", str(tmp_path / "o")]) == 0
    applied = json.loads((tmp_path / "o" / "timing.json").read_text())["summary"]["registration"]
    assert applied["source"] == "model metadata" and applied["matrix"] == document["matrix"]


def test_a_malformed_registration_is_refused_before_training(scene_sample, tmp_path, capsys):  # noqa: F811
    (tmp_path / "reg.json").write_text(json.dumps({**_document((5, 5)), "model": "warp"}))
    out = tmp_path / "run"
    args = ["--data", str(scene_sample), "--out", str(out), *SEGMENT_TINY]
    assert train.main([*args, "--registration", str(tmp_path / "reg.json")]) == 2
    assert "reg.json" in capsys.readouterr().err
    assert not (out / "checkpoints").exists()
