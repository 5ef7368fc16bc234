"""A run's RunInfo becomes the ONNX metadata of its export (every fact the runtime needs)."""

from __future__ import annotations

import pytest

from deepfusenet.export.run_metadata import info_from_run
from deepfusenet.runtime.onnx_metadata import ModelInfo
from deepfusenet.training.run_info import RunInfo, RunInfoError
from preprocessing.image_io import THERMAL_NORMALISATION

RUN = {
    "classes": ["grass", "non_vegetation", "trees", "vegetation"],
    "vegetation_classes": ["grass", "trees", "vegetation"],
    "image_size": 32,
    "backbone": "vgg16",
    "weights": "/w/vgg16_hed.weights.h5",
    "thermal_normalisation": THERMAL_NORMALISATION,
    "data": "/data/plants18",
    "data_fingerprint": "0123456789abcdef",
    "precision": "bf16",
}


def info(run: RunInfo, image_size: int = 32) -> ModelInfo:
    return info_from_run(
        run,
        model_kind="deepfusenet",
        inputs=("visual", "thermal"),
        output="probabilities",
        image_size=image_size,
        versions={"keras": "3.15.1", "tensorflow": "2.21.0", "tf2onnx": "1.17.0"},
        source="RUN/run.json",
        source_model="deepfusenet.keras",
    )


def test_run_facts_reach_the_metadata():
    made = info(RunInfo.from_dict(RUN))
    assert made.classes == tuple(RUN["classes"])
    assert made.vegetation_indices == [0, 2, 3]
    assert made.thermal_normalisation == THERMAL_NORMALISATION
    assert made.weights == RUN["weights"]
    assert made.extra == {
        "backbone": "vgg16",
        "trained_precision": "bf16",
        "data_fingerprint": "0123456789abcdef",
        "source_model": "deepfusenet.keras",
    }
    assert made.versions["tf2onnx"] == "1.17.0"
    assert made.label_region is None


def test_label_region_is_copied():
    made = info(RunInfo.from_dict({**RUN, "label_region": 12}))
    assert made.label_region == 12
    assert ModelInfo.from_props(made.to_props()).label_region == 12


def test_a_run_without_thermal_normalisation_gets_the_kits():
    run = RunInfo.from_dict({k: v for k, v in RUN.items() if k != "thermal_normalisation"})
    assert info(run).thermal_normalisation == THERMAL_NORMALISATION


def test_inconsistent_runs_are_refused():
    with pytest.raises(RunInfoError, match=r"RUN/run.json lacks \['classes'\]"):
        RunInfo.from_dict({k: v for k, v in RUN.items() if k != "classes"}, source="RUN/run.json")
    with pytest.raises(ValueError, match=r"RUN/run.json lacks \['weights'\]"):
        info(RunInfo.from_dict({k: v for k, v in RUN.items() if k != "weights"}))
    with pytest.raises(ValueError, match="image_size 32 but the model takes 64x64"):
        info(RunInfo.from_dict(RUN), image_size=64)
    with pytest.raises(ValueError, match="no vegetation class given"):
        info(RunInfo.from_dict({**RUN, "vegetation_classes": []}))


def test_the_registration_is_copied_and_read_back_by_the_runtime():
    from tests.preprocessing.registration_cases import rig_document

    matrix = [[1.0, 0.0, 5.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    document = rig_document(matrix, None)
    facts = {"segment_threshold": 0.5, "registration": document}
    made = info(RunInfo.from_dict({**RUN, **facts}))
    assert made.registration == document
    back = ModelInfo.from_props(made.to_props())
    assert back.warp("m.onnx").matrix.tolist() == matrix
    assert info(RunInfo.from_dict(RUN)).registration is None
