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
    assert options.int8_scheme == "portable"  # 7-bit weights: safe on every x86-64 CPU


def test_a_classifier_export_stores_its_pairs_and_the_int8_copy_carries_the_fp32_outputs(
    tmp_path, capsys
):
    import keras
    import numpy as np
    from keras import layers

    from deepfusenet.models.model_io import save_model
    from deepfusenet.runtime import engines, parity_pairs
    from deepfusenet.runtime.onnx_metadata import load_session
    from preprocessing.image_io import THERMAL_NORMALISATION

    keras.utils.set_random_seed(0)
    inputs = {name: keras.Input((16, 16, 3), name=name) for name in ("visual", "thermal")}
    pooled = [
        layers.GlobalAveragePooling2D()(layers.Rescaling(1 / 255)(x)) for x in inputs.values()
    ]
    outputs = layers.Dense(2, activation="softmax", name="predictions")(
        layers.Concatenate()(pooled)
    )
    model_path = save_model(keras.Model(inputs, outputs), tmp_path / "deepfusenet.keras")
    run = {**RUN, "image_size": 16, "backbone": "vgg16", "weights": "none",
           "thermal_normalisation": THERMAL_NORMALISATION}  # fmt: skip
    (tmp_path / "run.json").write_text(json.dumps(run))
    out = tmp_path / "deepfusenet.onnx"
    options = exporter.ExportOptions(
        model=model_path, out=out, verify_pairs=12, quantize="int8", min_agreement=0.0
    )
    assert exporter.run_export(options) == [out, out.with_suffix(".int8.onnx")]
    assert "stored 8 of the 12 generated pairs" in capsys.readouterr().out
    fp32 = load_session(out).get_modelmeta().custom_metadata_map
    int8 = load_session(out.with_suffix(".int8.onnx")).get_modelmeta().custom_metadata_map
    assert fp32[parity_pairs.KEY] == int8[parity_pairs.KEY]  # int8 is checked against fp32
    pairs = parity_pairs.stored_pairs(fp32)
    assert pairs.feeds[0]["visual"].shape == (8, 16, 16, 3) and pairs.outputs[0].shape == (8, 2)
    np.testing.assert_allclose(load_session(out).run(None, pairs.feeds[0])[0], pairs.outputs[0],
                               atol=1e-6)  # fmt: skip
    assert engines.engine_precision_of(int8, "fp32") == "int8"
