"""Reference pairs stored inside an exported ``.onnx``: inputs and onnxruntime fp32 outputs on them.

``export.py`` stores a few of the test pairs it verified the export on (window classifier: test
pairs at ``S x S``; segmenter: full test frames), with the float32 file's onnxruntime outputs on
them, in the metadata property :data:`KEY` (a base64 ``.npz``). The runtime's engines check a
new engine / precision against those outputs before the first frame
(:mod:`deepfusenet.runtime.engines`), so the check runs on real frames of the run's test split,
not on whatever the robot sees first. The key lies outside the ``deepfusenet.`` namespace so that
rewriting the metadata (the int8 copy's) keeps it: an int8 file carries the fp32 outputs and is
checked against fp32.

Pixels are stored as uint8 where they are whole numbers 0-255 (every frame read from disk),
else float32. NumPy only; no onnx or onnxruntime import.
"""

from __future__ import annotations

import base64
import binascii
import io
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: the ``metadata_props`` key holding the stored pairs
KEY = "deepfusenet_parity.pairs"
#: window-classifier pairs the export stores (top-1 agreement is judged on these)
CLASSIFIER_PAIRS = 8
#: full frames a segmenter export stores (pixel agreement is judged on all their pixels)
SEGMENTER_FRAMES = 2

Feeds = dict[str, np.ndarray]


@dataclass(frozen=True)
class StoredPairs:
    """Inputs and the reference outputs an export stored.

    Attributes
    ----------
    feeds : one ``{input name: (B, H, W, 3) float32 raw pixels 0-255}`` per call
    outputs : the first graph output of onnxruntime fp32 on each of ``feeds`` (float32)
    source : what the pairs are (e.g. ``"8 of 32 test pairs of plants18/sample"``)
    """

    feeds: tuple[Feeds, ...]
    outputs: tuple[np.ndarray, ...]
    source: str

    def __post_init__(self) -> None:
        if not self.feeds or len(self.feeds) != len(self.outputs):
            raise ValueError(
                f"stored pairs need one output per feed and at least one of each; got "
                f"{len(self.feeds)} feeds and {len(self.outputs)} outputs"
            )


def _pixels(array: np.ndarray) -> np.ndarray:
    array = np.asarray(array)
    whole = np.all(np.isfinite(array)) and np.array_equal(array, np.round(array))
    if whole and array.min() >= 0 and array.max() <= 255:
        return array.astype(np.uint8)
    return array.astype(np.float32)


def encode_pairs(pairs: StoredPairs) -> str:
    """``pairs`` as the text of the metadata property :data:`KEY` (base64 of a compressed npz)."""
    arrays: dict[str, np.ndarray] = {"source": np.array(pairs.source)}
    for index, (feeds, output) in enumerate(zip(pairs.feeds, pairs.outputs, strict=True)):
        for name, array in feeds.items():
            arrays[f"input/{index}/{name}"] = _pixels(array)
        arrays[f"output/{index}"] = np.asarray(output, np.float32)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def decode_pairs(text: str, source: str = "ONNX model") -> StoredPairs:
    """The :class:`StoredPairs` of :func:`encode_pairs`' text.

    Raises
    ------
    ValueError
        The text is not what :func:`encode_pairs` writes (the message names ``source``).
    """
    try:
        archive = np.load(io.BytesIO(base64.b64decode(text, validate=True)), allow_pickle=False)
        feeds: dict[int, Feeds] = {}
        outputs: dict[int, np.ndarray] = {}
        for key in archive.files:
            parts = key.split("/")
            if parts[0] == "input" and len(parts) == 3:
                feeds.setdefault(int(parts[1]), {})[parts[2]] = archive[key].astype(np.float32)
            elif parts[0] == "output" and len(parts) == 2:
                outputs[int(parts[1])] = archive[key].astype(np.float32)
        label = str(archive["source"])
    except (binascii.Error, ValueError, KeyError, OSError, zipfile.BadZipFile) as error:
        raise ValueError(
            f"{source}: metadata {KEY!r} is not the stored parity pairs export.py writes "
            f"({error}); re-export the model"
        ) from None
    if sorted(feeds) != sorted(outputs) or sorted(feeds) != list(range(len(feeds))):
        raise ValueError(f"{source}: metadata {KEY!r} has unmatched inputs and outputs")
    order = sorted(feeds)
    return StoredPairs(tuple(feeds[i] for i in order), tuple(outputs[i] for i in order), label)


def stored_pairs(props: Mapping[str, str], source: str = "ONNX model") -> StoredPairs | None:
    """The pairs stored in a model's metadata properties, or None (an export without them)."""
    text = props.get(KEY)
    return None if text is None else decode_pairs(text, source)


def attach_pairs(model_proto: Any, pairs: StoredPairs) -> None:
    """Store ``pairs`` in an ``onnx.ModelProto``'s ``metadata_props`` (replacing any stored)."""
    kept = [(p.key, p.value) for p in model_proto.metadata_props if p.key != KEY]
    del model_proto.metadata_props[:]
    for key, value in [*kept, (KEY, encode_pairs(pairs))]:
        entry = model_proto.metadata_props.add()
        entry.key, entry.value = key, value
