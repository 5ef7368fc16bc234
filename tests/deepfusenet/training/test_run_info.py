"""run.json, the run contract: written and read by RunInfo, version 1, clear errors naming the file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deepfusenet.training.run_info import FORMAT_VERSION, RunInfo, RunInfoError

REPO = Path(__file__).resolve().parents[3]
# a run.json as the trainer wrote it before format_version and label_region existed
OLD_RUN = {
    "classes": ["grass", "non_vegetation", "trees", "vegetation"],
    "vegetation_classes": ["grass", "trees", "vegetation"],
    "image_size": 32,
    "backbone": "vgg16",
    "weights": "none",
    "thermal_normalisation": "per-image min-max to 0-255",
    "data": "/data/plants18",
    "data_fingerprint": "0123456789abcdef",
    "precision": "fp32",
    "seed": 0,
    "stages": ["bottleneck", "finetune", "fuse"],
    "keras_version": "3.15.1",
}


def test_round_trip_through_the_file(tmp_path):
    run = RunInfo.from_dict({**OLD_RUN, "label_region": 12})
    path = run.write(tmp_path / "run.json")
    assert RunInfo.read(path) == run
    written = json.loads(path.read_text())
    assert next(iter(written)) == "format_version" and written["format_version"] == 1
    assert set(written) == {*OLD_RUN, "format_version", "label_region"}  # every field kept
    assert written["label_region"] == 12 and written["stages"] == OLD_RUN["stages"]


SEGMENT = {
    "segment_threshold": 0.55,
    "segment_crop": 128,
    "segment_modality_dropout": 0.25,
    "segment_precision": "bf16",
    "segment_scenes": "/data/plants18/scenes",
    "segment_split": {"train": ["scene_000_day"], "val": ["scene_001_day"], "test": ["s2"]},
}


def test_segment_fields_round_trip_and_are_absent_without_a_segmenter(tmp_path):
    run = RunInfo.from_dict({**OLD_RUN, **SEGMENT})
    written = json.loads(run.write(tmp_path / "run.json").read_text())
    assert {key: written[key] for key in SEGMENT} == SEGMENT
    assert RunInfo.read(tmp_path / "run.json") == run
    plain = json.loads(RunInfo.from_dict(OLD_RUN).write(tmp_path / "plain.json").read_text())
    assert not any(key.startswith("segment_") for key in plain)
    assert RunInfo.read(tmp_path / "plain.json").segment_threshold is None


def test_the_segmenter_architecture_round_trips_and_older_segmenters_are_vgg16(tmp_path):
    compact = RunInfo.from_dict({**OLD_RUN, **SEGMENT, "segment_arch": "compact"})
    written = json.loads(compact.write(tmp_path / "run.json").read_text())
    assert written["segment_arch"] == "compact"
    assert RunInfo.read(tmp_path / "run.json").segmenter_arch == "compact"
    assert RunInfo.from_dict({**OLD_RUN, **SEGMENT}).segmenter_arch == "vgg16"  # before the key
    assert RunInfo.from_dict(OLD_RUN).segmenter_arch is None  # no segmenter


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"segment_threshold": 1.5}, "segment_threshold must be a number in"),
        ({"segment_threshold": "0.5"}, "segment_threshold must be a number"),
        ({"segment_crop": 0}, "segment_crop must be a positive"),
        ({"segment_arch": "resnet"}, "segment_arch must be one of vgg16, compact"),
        ({"segment_split": {"holdout": ["a"]}}, "segment_split must map train/val/test"),
    ],
)
def test_bad_segment_fields_are_refused_naming_the_file(tmp_path, change, message):
    (tmp_path / "run.json").write_text(json.dumps({**OLD_RUN, **SEGMENT, **change}))
    with pytest.raises(RunInfoError, match=f"run.json: {message}"):
        RunInfo.read(tmp_path / "run.json")


def test_a_file_without_format_version_is_version_1(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps(OLD_RUN))
    run = RunInfo.read(tmp_path / "run.json")
    assert run.format_version == FORMAT_VERSION == 1
    assert run.label_region is None  # labelled by whole windows
    assert run.classes == tuple(OLD_RUN["classes"]) and run.image_size == 32
    minimal = RunInfo.from_dict(
        {k: OLD_RUN[k] for k in ("classes", "vegetation_classes", "image_size")}
    )
    assert minimal.weights is None and minimal.stages == ()


def test_a_newer_format_is_refused_naming_the_file(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps({**OLD_RUN, "format_version": 2}))
    with pytest.raises(
        RunInfoError, match=r"run\.json: format_version 2: this kit reads run\.json format 1"
    ):
        RunInfo.read(tmp_path / "run.json")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", r"is not readable JSON"),
        ("[1, 2]", r"must hold a JSON object, got list"),
        (json.dumps({"classes": ["a"]}), r"lacks \['vegetation_classes', 'image_size'\]"),
        (
            json.dumps({**OLD_RUN, "vegetation_class": ["a"]}),
            r"unknown keys \['vegetation_class'\]",
        ),
        (json.dumps({**OLD_RUN, "classes": "grass"}), r"classes must be a list of names"),
        (json.dumps({**OLD_RUN, "image_size": "32"}), r"image_size must be an integer, got '32'"),
        (json.dumps({**OLD_RUN, "image_size": 0}), r"image_size must be a positive number"),
        (json.dumps({**OLD_RUN, "label_region": 1.5}), r"label_region must be an integer"),
        (json.dumps({**OLD_RUN, "label_region": 0}), r"label_region must be a positive number"),
        (json.dumps({**OLD_RUN, "weights": 3}), r"weights must be text or null"),
        (
            json.dumps({**OLD_RUN, "vegetation_classes": ["moss"]}),
            r"vegetation_classes \['moss'\] are not among classes",
        ),
    ],
)
def test_malformed_run_json_names_the_file(tmp_path, text, message):
    path = tmp_path / "run.json"
    path.write_text(text)
    with pytest.raises(RunInfoError, match=str(path).replace(".", r"\.") + ".*" + message):
        RunInfo.read(path)


def test_a_missing_file_says_what_to_do(tmp_path):
    with pytest.raises(
        RunInfoError, match=r"run\.json not found: it is written by `python train\.py"
    ):
        RunInfo.read(tmp_path / "run.json")
    with pytest.raises(RunInfoError, match=r"not found: pass --run-json"):
        RunInfo.read(tmp_path / "run.json", missing_hint="pass --run-json")


def test_reading_a_run_imports_no_tensorflow():
    probe = (
        "import sys, deepfusenet.training.run_info; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('tensorflow', 'keras')))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


# ------------------------------------------------------------- patches.json -> run.json -> ONNX
def tiny_scenes(root: Path) -> Path:
    """Three 16 x 24 scenes (visual/, ir/, masks/ PNGs) whose left 8 columns are vegetation."""
    import cv2

    for kind in ("visual", "ir", "masks"):
        (root / kind).mkdir(parents=True)
    for number in range(1, 4):
        visual = np.zeros((16, 24, 3), np.uint8)
        visual[:, :8, 1] = 200
        mask = np.zeros((16, 24), np.uint8)
        mask[:, :8] = 255
        cv2.imwrite(str(root / "visual" / f"{number:03d}.png"), visual)
        cv2.imwrite(str(root / "ir" / f"{number:03d}.png"), np.full((16, 24), 100, np.uint8))
        cv2.imwrite(str(root / "masks" / f"{number:03d}.png"), mask)
    return root


@pytest.mark.parametrize(("label_region", "expected"), [(4, 4), (None, None)])
def test_label_region_travels_from_patches_to_the_onnx_metadata(tmp_path, label_region, expected):
    from deepfusenet.export.run_metadata import info_from_run
    from deepfusenet.runtime.onnx_metadata import ModelInfo
    from deepfusenet.scenes.scene_patches import build_patches
    from deepfusenet.training.trainer import TrainConfig, Training

    manifest = build_patches(
        tiny_scenes(tmp_path / "scenes"),
        tmp_path / "patches",
        window=8,
        stride=8,
        splits={"train": ["001"], "val": ["002"], "test": ["003"]},
        label_region=label_region,
    )
    assert manifest["label_region"] == (label_region or 8)  # the builder writes the window
    config = TrainConfig(data=str(tmp_path / "patches"), out=str(tmp_path / "run"), weights="none")
    Training(config, log=lambda message: None).prepare_folder()
    run = RunInfo.read(tmp_path / "run" / "run.json")
    assert run.label_region == expected
    assert json.loads((tmp_path / "run" / "run.json").read_text())["label_region"] == expected
    info = info_from_run(
        run, model_kind="deepfusenet", inputs=("visual", "thermal"), output="p", image_size=224
    )
    assert ModelInfo.from_props(info.to_props()).label_region == expected


@pytest.mark.parametrize(
    ("manifest", "expected"),
    [
        ({"window": 24, "label_region": 12}, 12),
        ({"window": 24, "label_region": 24}, None),
        ({"window": 24, "label_region": None}, None),
        ({"window": 24}, None),
    ],  # fmt: skip
)
def test_dataset_label_region(tmp_path, manifest, expected):
    from deepfusenet.training.trainer import dataset_label_region

    assert dataset_label_region(tmp_path) is None  # no patches.json: plants18 data
    (tmp_path / "patches.json").write_text(json.dumps(manifest))
    assert dataset_label_region(tmp_path) == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{", "is not readable JSON"),
        ('{"window": 24, "label_region": "12"}', "label_region must be"),
    ],
)
def test_malformed_patches_json_names_the_file(tmp_path, text, message):
    from deepfusenet.training.trainer import RunError, dataset_label_region

    (tmp_path / "patches.json").write_text(text)
    with pytest.raises(RunError, match=r"patches\.json.*" + message):
        dataset_label_region(tmp_path)


def _registration_document() -> dict:
    from tests.preprocessing.registration_cases import rig_document

    return rig_document([[1.0, 0.0, -3.0], [0.0, 1.0, 2.0], [0.0, 0.0, 1.0]], (24, 32))


def test_registration_round_trips_and_older_files_read_none(tmp_path):
    document = _registration_document()
    run = RunInfo.from_dict({**OLD_RUN, **SEGMENT, "registration": document})
    path = run.write(tmp_path / "run.json")
    assert RunInfo.read(path).registration == document
    assert json.loads(path.read_text())["registration"] == document
    plain = RunInfo.from_dict({**OLD_RUN, **SEGMENT})
    assert plain.registration is None
    assert "registration" not in json.loads(plain.write(tmp_path / "plain.json").read_text())
    with pytest.raises(RunInfoError, match="registration.*not a registration file"):
        RunInfo.from_dict({**OLD_RUN, **SEGMENT, "registration": {"matrix": []}})


def test_requested_weights_are_recorded_beside_the_resolved_ones(tmp_path):
    old = RunInfo.from_dict(OLD_RUN)
    assert old.weights_requested is None  # files from before the field still read
    run = RunInfo.from_dict({**OLD_RUN, "weights": "none", "weights_requested": "auto"})
    path = run.write(tmp_path / "run.json")
    assert json.loads(path.read_text())["weights_requested"] == "auto"
    assert RunInfo.read(path) == run
    with pytest.raises(RunInfoError, match="weights_requested must be text"):
        RunInfo.from_dict({**OLD_RUN, "weights_requested": 1})


def test_a_scene_datasets_registration_reaches_run_json_and_the_onnx_metadata(tmp_path):
    # scene_patches --registration keeps the reg.json document in patches.json; a window
    # classifier trained on those windows records it, and its export carries it to the robot
    from deepfusenet.export.run_metadata import info_from_run
    from deepfusenet.training.trainer import dataset_registration

    document = _registration_document()
    (tmp_path / "patches.json").write_text(
        json.dumps({"window": 32, "label_region": 32, "registration": {"document": document}})
    )
    assert dataset_registration(tmp_path) == document
    assert dataset_registration(tmp_path / "elsewhere") is None  # plants18 data: no manifest
    run = RunInfo.from_dict({**OLD_RUN, "registration": dataset_registration(tmp_path)})
    info = info_from_run(
        run, model_kind="deepfusenet", inputs=("visual", "thermal"), output="p", image_size=32
    )
    assert info.registration == document
