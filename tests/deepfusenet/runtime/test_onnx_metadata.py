"""ONNX metadata: written into metadata_props, read back by path, session or proto."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime
import pytest
from onnx import TensorProto, helper

from deepfusenet.runtime.onnx_metadata import PREFIX, ModelInfo, read_metadata, write_metadata
from preprocessing.image_io import THERMAL_NORMALISATION

CLASSES = ["grass", "non_vegetation", "trees", "vegetation"]
# what deepfusenet.export.run_metadata.info_from_run makes of a run (tests/deepfusenet/export)
INFO = {
    "model_kind": "deepfusenet",
    "classes": tuple(CLASSES),
    "vegetation_classes": ("grass", "trees", "vegetation"),
    "inputs": ("visual", "thermal"),
    "output": "probabilities",
    "image_size": 32,
    "thermal_normalisation": THERMAL_NORMALISATION,
    "weights": "/w/vgg16_hed.weights.h5",
    "versions": {"keras": "3.15.1", "tensorflow": "2.21.0", "tf2onnx": "1.17.0"},
    "extra": {
        "backbone": "vgg16",
        "trained_precision": "bf16",
        "data_fingerprint": "0123456789abcdef",
        "source_model": "deepfusenet.keras",
    },
}


def info(**changes) -> ModelInfo:
    return ModelInfo(**{**INFO, **changes})


def identity_model() -> onnx.ModelProto:
    graph = helper.make_graph(
        [helper.make_node("Identity", ["visual"], ["probabilities"])],
        "identity",
        [helper.make_tensor_value_info("visual", TensorProto.FLOAT, ["batch", 4])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["batch", 4])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model


def test_facts_reach_the_props():
    made = info()
    assert made.vegetation_indices == [0, 2, 3]
    props = made.to_props()
    assert json.loads(props[PREFIX + "classes"]) == CLASSES
    assert props[PREFIX + "image_size"] == "32"
    assert json.loads(props[PREFIX + "channel_order"])["visual"] == "RGB"
    assert json.loads(props[PREFIX + "versions"])["tf2onnx"] == "1.17.0"


def test_round_trip_through_a_file(tmp_path):
    model = identity_model()
    foreign = model.metadata_props.add()
    foreign.key, foreign.value = "converter", "kept"
    write_metadata(model, info())
    write_metadata(model, info(precision="int8-qdq"))  # rewriting replaces, never duplicates
    keys = [p.key for p in model.metadata_props]
    assert len(keys) == len(set(keys)) and "converter" in keys
    path = tmp_path / "m.onnx"
    onnx.save(model, str(path))
    from_path = read_metadata(path)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert from_path == read_metadata(session) == read_metadata(model)
    assert from_path == info(precision="int8-qdq")
    out = session.run(None, {"visual": np.ones((2, 4), np.float32)})[0]
    assert out.shape == (2, 4)  # metadata does not touch the graph


def test_missing_metadata_names_the_keys(tmp_path):
    path = tmp_path / "bare.onnx"
    onnx.save(identity_model(), str(path))
    with pytest.raises(ValueError, match=r"bare\.onnx lacks the DeepFuseNet metadata.*classes"):
        read_metadata(path)
    with pytest.raises(ValueError, match="does not exist"):
        read_metadata(tmp_path / "none.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        read_metadata(tmp_path / "junk.onnx")


def test_malformed_or_newer_metadata_is_refused():
    props = info().to_props()
    with pytest.raises(ValueError, match="malformed"):
        ModelInfo.from_props({**props, PREFIX + "classes": "[not json"})
    with pytest.raises(ValueError, match="metadata format '9'"):
        ModelInfo.from_props({**props, PREFIX + "format_version": "9"})


def test_inconsistent_infos_are_refused():
    with pytest.raises(ValueError, match=r"vegetation classes \['moss'\] are not among"):
        info(vegetation_classes=("moss",))
    with pytest.raises(ValueError, match="no vegetation class given"):
        info(vegetation_classes=())
    with pytest.raises(ValueError, match="precision 'int4'"):
        info(precision="int4")


def test_label_region_is_optional_and_round_trips():
    whole = info()
    assert whole.label_region is None and PREFIX + "label_region" not in whole.to_props()
    assert ModelInfo.from_props(whole.to_props()).label_region is None  # absent = whole window
    centre = info(label_region=12)
    props = centre.to_props()
    assert props[PREFIX + "label_region"] == "12"
    assert ModelInfo.from_props(props) == centre
    with pytest.raises(ValueError, match="malformed"):
        ModelInfo.from_props({**props, PREFIX + "label_region": "twelve"})
    with pytest.raises(ValueError, match="label_region must be a positive number of pixels"):
        info(label_region=0)
