"""The runtime applies the warp the model was trained with (its metadata) unless told another."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import onnx
import pytest
from test_runtime import SIZE, _registration_file, _write, half_green_frame, write_colour_model

from deepfusenet.runtime.onnx_metadata import ModelInfo, read_metadata, write_metadata
from deepfusenet.runtime.vegetation_runtime import main

SHIFT = [[1.0, 0.0, -float(SIZE)], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def _with_registration(path, document: dict):
    proto = onnx.load(str(path))
    write_metadata(proto, dataclasses.replace(read_metadata(proto), registration=document))
    onnx.save(proto, str(path))
    return path


def _frames(tmp_path):
    """A thermal-only model and a pair whose warm patch the thermal camera sees SIZE px right."""
    for folder in ("visual", "ir"):
        (tmp_path / folder).mkdir()
    thermal = np.zeros((SIZE, 4 * SIZE), np.uint8)
    thermal[:, SIZE : 2 * SIZE] = 255
    _write(tmp_path / "visual" / "a.png", half_green_frame(SIZE, 4 * SIZE))
    _write(tmp_path / "ir" / "a.png", thermal)
    model = write_colour_model(tmp_path / "thermal.onnx", inputs=("thermal",))
    argv = ["--model", str(model), "--visual", str(tmp_path / "visual")]
    return model, thermal.shape, [*argv, "--thermal", str(tmp_path / "ir"), "--stride", str(SIZE)]


def _mask_and_summary(out):
    mask = cv2.imread(str(out / "a_mask.png"), cv2.IMREAD_UNCHANGED)
    return mask, json.loads((out / "timing.json").read_text())["summary"]["registration"]


def test_the_model_s_registration_is_applied_by_default(tmp_path, capsys):
    model, shape, argv = _frames(tmp_path)
    document = json.loads(_registration_file(tmp_path / "reg.json", SHIFT, shape).read_text())
    _with_registration(model, document)
    assert main([*argv, "--out", str(tmp_path / "out")]) == 0
    mask, applied = _mask_and_summary(tmp_path / "out")
    assert (mask[:, :SIZE] == 255).all() and not mask[:, SIZE:].any()  # warped: patch moved left
    assert applied["source"] == "model metadata" and applied["matrix"] == SHIFT
    assert str(model) in applied["file"]


def test_an_explicit_registration_overrides_the_model_s(tmp_path, capsys):
    model, shape, argv = _frames(tmp_path)
    document = json.loads(_registration_file(tmp_path / "reg.json", SHIFT, shape).read_text())
    _with_registration(model, document)
    identity = _registration_file(tmp_path / "identity.json", np.eye(3).tolist(), shape)
    assert main([*argv, "--out", str(tmp_path / "out"), "--registration", str(identity)]) == 0
    mask, applied = _mask_and_summary(tmp_path / "out")
    assert (mask[:, SIZE : 2 * SIZE] == 255).all() and not mask[:, :SIZE].any()  # not warped
    assert applied["source"] == "--registration" and applied["file"] == str(identity)


def test_a_model_without_registration_warps_nothing(tmp_path, capsys):
    _, _, argv = _frames(tmp_path)
    assert main([*argv, "--out", str(tmp_path / "out")]) == 0
    assert _mask_and_summary(tmp_path / "out")[1] is None


def test_model_info_round_trips_and_checks_the_registration(tmp_path):
    document = json.loads(_registration_file(tmp_path / "r.json", SHIFT, (8, 32)).read_text())
    info = ModelInfo(
        model_kind="deepfusenet", classes=("non_vegetation", "vegetation"),
        vegetation_classes=("vegetation",), inputs=("visual", "thermal"), output="p",
        image_size=8, thermal_normalisation="t", weights="none", registration=document,
    )  # fmt: skip
    back = ModelInfo.from_props(info.to_props())
    assert back.registration == document
    assert np.allclose(back.warp().matrix, SHIFT)
    assert "deepfusenet.registration" not in dataclasses.replace(info, registration=None).to_props()
    with pytest.raises(ValueError, match="not a registration file"):
        dataclasses.replace(info, registration={"matrix": SHIFT})
