"""The reference pairs an export stores inside its .onnx: round trip, compact pixels, bad text."""

from __future__ import annotations

import base64
import io

import numpy as np
import onnx
import pytest
from test_dense_inference import write_segmenter

from deepfusenet.runtime import parity_pairs
from deepfusenet.runtime.onnx_metadata import ModelInfo, write_metadata
from deepfusenet.runtime.parity_pairs import StoredPairs


def _pairs(rng, whole=True):
    frames = rng.integers(0, 256, (1, 7, 9, 3)).astype(np.float32)
    if not whole:
        frames = frames + 0.25
    feeds = ({"visual": frames, "thermal": frames[..., ::-1].copy()},)
    return StoredPairs(feeds, (rng.uniform(0, 1, (1, 7, 9, 1)).astype(np.float32),), "2 frames")


@pytest.mark.parametrize("whole", [True, False])
def test_round_trip_is_exact_for_whole_and_fractional_pixels(whole):
    pairs = _pairs(np.random.default_rng(0), whole)
    back = parity_pairs.decode_pairs(parity_pairs.encode_pairs(pairs))
    assert back.source == "2 frames" and len(back.feeds) == 1
    for name in ("visual", "thermal"):
        assert back.feeds[0][name].dtype == np.float32
        np.testing.assert_array_equal(back.feeds[0][name], pairs.feeds[0][name])
    np.testing.assert_array_equal(back.outputs[0], pairs.outputs[0])


@pytest.mark.parametrize("whole, dtype", [(True, np.uint8), (False, np.float32)])
def test_whole_pixels_are_stored_as_uint8(whole, dtype):
    text = parity_pairs.encode_pairs(_pairs(np.random.default_rng(0), whole))
    archive = np.load(io.BytesIO(base64.b64decode(text)))
    assert archive["input/0/visual"].dtype == dtype
    assert archive["output/0"].dtype == np.float32


def test_attached_pairs_survive_a_metadata_rewrite_and_a_file(tmp_path):
    path = write_segmenter(tmp_path / "seg.onnx")
    model = onnx.load(str(path))
    parity_pairs.attach_pairs(model, _pairs(np.random.default_rng(1)))
    parity_pairs.attach_pairs(model, _pairs(np.random.default_rng(2)))  # replaces, no duplicate
    props = {p.key: p.value for p in model.metadata_props}
    write_metadata(model, ModelInfo.from_props(props))  # the int8 copy rewrites deepfusenet.*
    assert [p.key for p in model.metadata_props].count(parity_pairs.KEY) == 1
    onnx.save(model, str(path))
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    expected = _pairs(np.random.default_rng(2)).outputs[0]
    np.testing.assert_array_equal(parity_pairs.stored_pairs(props).outputs[0], expected)
    assert parity_pairs.stored_pairs({}) is None


def test_text_that_is_not_stored_pairs_is_refused_naming_the_file():
    with pytest.raises(ValueError, match=r"m\.onnx: metadata 'deepfusenet_parity.pairs'"):
        parity_pairs.stored_pairs({parity_pairs.KEY: "not base64 !"}, source="m.onnx")
    with pytest.raises(ValueError, match="one output per feed"):
        StoredPairs((), (), "none")
