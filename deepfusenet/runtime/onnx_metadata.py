"""What an exported ONNX model means, stored inside it (``metadata_props``) and read back.

The robot runtime reads every setting it needs from here (class names in output order, which
classes count as vegetation, the input names, size, layout and channel order, how thermal frames
are normalised), so an ``.onnx`` file is self-describing and no separate config can drift from it.

Keys are prefixed ``deepfusenet.``; list values are JSON arrays, everything else a plain string.
Writing needs the ``onnx`` package (:func:`write_metadata`, used by ``export.py``); reading needs
only ``onnxruntime`` (:func:`read_metadata`, :func:`load_session`), and this module imports neither at import time.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PREFIX = "deepfusenet."
FORMAT_VERSION = "1"
INPUT_LAYOUT = "NHWC"
PIXEL_RANGE = "raw float32 pixels 0-255 (scaling and normalisation are inside the graph)"
CHANNEL_ORDER = {"visual": "RGB", "thermal": "normalised thermal grey repeated on 3 channels"}
PRECISIONS = ("fp32", "int8-qdq", "fp16")
#: ``model_kind`` of the dense segmenter: one pass per frame, a per-pixel output (the runtime's
#: dense path, :mod:`deepfusenet.runtime.dense_inference`).
SEGMENTER_KIND = "segmenter"
#: ``dense_output`` values: what the segmenter's output holds per pixel.
DENSE_OUTPUTS = ("vegetation_probability", "class_probabilities")

_REQUIRED = (
    "format_version",
    "model_kind",
    "classes",
    "vegetation_classes",
    "inputs",
    "output",
    "image_size",
    "input_layout",
    "pixel_range",
    "channel_order",
    "thermal_normalisation",
    "weights",
    "precision",
)
_LISTS = ("classes", "vegetation_classes", "inputs")
_JSON_OBJECTS = ("channel_order", "versions", "extra")
_OPTIONAL_FLOATS = ("threshold", "modality_dropout")


@dataclass(frozen=True)
class ModelInfo:
    """The meaning of an exported model's inputs and outputs.

    Attributes
    ----------
    model_kind : which run-folder model this is (``deepfusenet``, ``safe_cnn``,
        ``finetune_visual``, ``finetune_thermal``, ...)
    classes : class names in the order of the output's columns
    vegetation_classes : the classes whose probabilities sum to "vegetation"
    inputs : ONNX input names in order, each ``(batch, image_size, image_size, 3)`` float32
    output : the ONNX output name (softmax probabilities, ``(batch, len(classes))``)
    image_size : side ``S`` of the square inputs, pixels
    thermal_normalisation : ``preprocessing.image_io.THERMAL_NORMALISATION`` of the training run
    weights : what the backbone was initialised from (``imagenet``, ``none`` or a file path)
    precision : ``fp32``, ``int8-qdq`` or ``fp16``
    input_layout, pixel_range, channel_order : how to feed the inputs
    versions : library versions that produced the file (keras, tensorflow, tf2onnx, ...)
    extra : anything else worth keeping (backbone, data fingerprint, source model file, ...)
    label_region : the side of the central square whose mask labelled each training window, in
        pixels of the training window (``patches.json`` -> ``run.json`` ``label_region``); the
        windowed inference pools each window's answer over that centre. None (key
        ``deepfusenet.label_region`` absent): the whole window
    dense_output : segmenters only (``model_kind`` ``segmenter``): ``vegetation_probability``
        (output ``(batch, H, W, 1)`` sigmoid) or ``class_probabilities`` (``(batch, H, W,
        len(classes))`` softmax); ``inputs`` are then ``(batch, H, W, 3)`` of any H, W and
        ``image_size`` is the side of the training crops. None for window classifiers
    threshold : the operating threshold on the vegetation probability chosen on the validation
        scenes (run.json ``segment_threshold``); None: not recorded (the runtime's default)
    missing_stream_pixel : the raw RGB pixel (0-255) a stream that is down is filled with, as
        modality dropout did in training (the ImageNet mean RGB); None: not recorded
    modality_dropout : the chance in [0, 1] that a training sample lost one stream (0: trained
        without modality dropout); None: not known
    registration : the ``reg.json`` contents (``python -m preprocessing.register``, run.json
        ``registration``) whose warp aligned the thermal frames the model was trained on; the
        runtime applies it unless given another (key ``deepfusenet.registration``, JSON). None
        (key absent): trained on the frames as stored
    segmenter_arch : segmenters only: the architecture (run.json ``segment_arch``,
        ``--segmenter-arch``: ``vgg16`` or ``compact``); None (key ``deepfusenet.segmenter_arch``
        absent): a window classifier, or a segmenter exported before the key (VGG16)
    """

    model_kind: str
    classes: tuple[str, ...]
    vegetation_classes: tuple[str, ...]
    inputs: tuple[str, ...]
    output: str
    image_size: int
    thermal_normalisation: str
    weights: str
    precision: str = "fp32"
    input_layout: str = INPUT_LAYOUT
    pixel_range: str = PIXEL_RANGE
    channel_order: Mapping[str, str] = field(default_factory=lambda: dict(CHANNEL_ORDER))
    versions: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, str] = field(default_factory=dict)
    label_region: int | None = None
    dense_output: str | None = None
    threshold: float | None = None
    missing_stream_pixel: tuple[float, ...] | None = None
    modality_dropout: float | None = None
    registration: Mapping[str, Any] | None = None
    segmenter_arch: str | None = None

    def __post_init__(self) -> None:
        if not self.classes:
            raise ValueError("ModelInfo needs at least one class name")
        unknown = [name for name in self.vegetation_classes if name not in self.classes]
        if unknown:
            raise ValueError(
                f"vegetation classes {unknown} are not among the classes {list(self.classes)}; "
                "fix 'vegetation_classes' in run.json"
            )
        if not self.vegetation_classes:
            raise ValueError(
                "no vegetation class given: a vegetation mask cannot be computed; set "
                "'vegetation_classes' in run.json (e.g. every class but non_vegetation)"
            )
        if not self.inputs:
            raise ValueError("ModelInfo needs at least one input name")
        if int(self.image_size) < 1:
            raise ValueError(
                f"image_size must be a positive number of pixels, got {self.image_size}"
            )
        if self.label_region is not None and int(self.label_region) < 1:
            raise ValueError(
                f"label_region must be a positive number of pixels or absent, got "
                f"{self.label_region}"
            )
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision {self.precision!r} is not one of {PRECISIONS}")
        if self.dense_output is not None and self.dense_output not in DENSE_OUTPUTS:
            raise ValueError(f"dense_output {self.dense_output!r} is not one of {DENSE_OUTPUTS}")
        if (self.model_kind == SEGMENTER_KIND) != (self.dense_output is not None):
            raise ValueError(
                f"model_kind {self.model_kind!r} with dense_output {self.dense_output!r}: a "
                f"{SEGMENTER_KIND!r} model needs a dense_output and only it has one; re-export "
                "the model with this kit's export.py"
            )
        for name in _OPTIONAL_FLOATS:
            value = getattr(self, name)
            if value is not None and not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1] or be absent, got {value}")
        if self.missing_stream_pixel is not None and len(self.missing_stream_pixel) != 3:
            raise ValueError(
                f"missing_stream_pixel must be 3 RGB values, got {self.missing_stream_pixel}"
            )
        if self.registration is not None:
            self.warp("model metadata")  # a malformed one fails on reading, not on the robot

    def warp(self, source: str = "ONNX model"):
        """The registration the model was trained with, or None
        (:class:`preprocessing.registration_file.Registration`; ``source`` names it in errors
        and in ``Registration.summary()['file']``)."""
        if self.registration is None:
            return None
        from preprocessing.registration_file import parse_registration

        return parse_registration(dict(self.registration), f"{source} [{PREFIX}registration]")

    @property
    def is_dense(self) -> bool:
        """True for a per-pixel segmenter (one pass per frame), False for a window classifier."""
        return self.dense_output is not None

    @property
    def vegetation_indices(self) -> list[int]:
        """Output columns that sum to the vegetation probability, in ``classes`` order."""
        return [i for i, name in enumerate(self.classes) if name in self.vegetation_classes]

    def to_props(self) -> dict[str, str]:
        """The ``metadata_props`` entries (key -> string value), keys prefixed ``deepfusenet.``."""
        values: dict[str, Any] = {
            "format_version": FORMAT_VERSION,
            "model_kind": self.model_kind,
            "classes": list(self.classes),
            "vegetation_classes": list(self.vegetation_classes),
            "inputs": list(self.inputs),
            "output": self.output,
            "image_size": str(int(self.image_size)),
            "input_layout": self.input_layout,
            "pixel_range": self.pixel_range,
            "channel_order": dict(self.channel_order),
            "thermal_normalisation": self.thermal_normalisation,
            "weights": self.weights,
            "precision": self.precision,
            "versions": dict(self.versions),
            "extra": dict(self.extra),
        }
        if self.label_region is not None:
            values["label_region"] = str(int(self.label_region))
        if self.dense_output is not None:
            values["dense_output"] = self.dense_output
        if self.segmenter_arch is not None:
            values["segmenter_arch"] = self.segmenter_arch
        for name in _OPTIONAL_FLOATS:
            if getattr(self, name) is not None:
                values[name] = repr(float(getattr(self, name)))
        if self.missing_stream_pixel is not None:
            values["missing_stream_pixel"] = [float(v) for v in self.missing_stream_pixel]
        if self.registration is not None:
            values["registration"] = dict(self.registration)
        return {
            PREFIX + key: value if isinstance(value, str) else json.dumps(value)
            for key, value in values.items()
        }

    @classmethod
    def from_props(cls, props: Mapping[str, str], source: str = "ONNX model") -> ModelInfo:
        """Parse ``metadata_props`` written by :meth:`to_props`.

        Raises
        ------
        ValueError
            Keys missing (the file was not written by ``export.py``), or values that do not parse;
            the message names ``source`` and every missing key.
        """
        ours = {key[len(PREFIX) :]: value for key, value in props.items() if key.startswith(PREFIX)}
        missing = [key for key in _REQUIRED if key not in ours]
        if missing:
            raise ValueError(
                f"{source} lacks the DeepFuseNet metadata {[PREFIX + key for key in missing]}; "
                "export it with `python export.py --model RUN/deepfusenet.keras --out X.onnx`"
            )
        if ours["format_version"] != FORMAT_VERSION:
            raise ValueError(
                f"{source} has metadata format {ours['format_version']!r}; this runtime reads "
                f"format {FORMAT_VERSION!r}: re-export the model with this kit's export.py"
            )
        parsed: dict[str, Any] = {}
        try:
            for key in _LISTS:
                parsed[key] = tuple(str(item) for item in json.loads(ours[key]))
            for key in _JSON_OBJECTS:
                parsed[key] = json.loads(ours.get(key, "{}"))
            parsed["image_size"] = int(ours["image_size"])
            if "label_region" in ours:
                parsed["label_region"] = int(ours["label_region"])
            for key in _OPTIONAL_FLOATS:
                if key in ours:
                    parsed[key] = float(ours[key])
            if "missing_stream_pixel" in ours:
                pixel = json.loads(ours["missing_stream_pixel"])
                parsed["missing_stream_pixel"] = tuple(float(value) for value in pixel)
            if "dense_output" in ours:
                parsed["dense_output"] = ours["dense_output"]
            if "segmenter_arch" in ours:
                parsed["segmenter_arch"] = ours["segmenter_arch"]
            if "registration" in ours:
                parsed["registration"] = json.loads(ours["registration"])
        except (json.JSONDecodeError, TypeError, ValueError) as error:
            raise ValueError(f"{source}: malformed DeepFuseNet metadata ({error})") from None
        scalars = ("model_kind", "output", "input_layout", "pixel_range")
        scalars += ("thermal_normalisation", "weights", "precision")
        parsed.update({key: ours[key] for key in scalars})
        return cls(**parsed)


def write_metadata(model_proto: Any, info: ModelInfo) -> None:
    """Replace the ``deepfusenet.*`` entries of an ``onnx.ModelProto``'s ``metadata_props``.

    Entries with other keys (e.g. a converter's own) are kept.
    """
    props = info.to_props()
    kept = [(p.key, p.value) for p in model_proto.metadata_props if not p.key.startswith(PREFIX)]
    del model_proto.metadata_props[:]
    for key, value in [*kept, *sorted(props.items())]:
        entry = model_proto.metadata_props.add()
        entry.key, entry.value = key, value


def read_metadata(source: Any) -> ModelInfo:
    """Read a model's :class:`ModelInfo`.

    Parameters
    ----------
    source : an ``.onnx`` path, an ``onnxruntime.InferenceSession`` or an ``onnx.ModelProto``

    Raises
    ------
    ValueError
        The file is missing or not ONNX, or carries no DeepFuseNet metadata.
    """
    if hasattr(source, "get_modelmeta"):
        return ModelInfo.from_props(source.get_modelmeta().custom_metadata_map)
    if hasattr(source, "metadata_props"):
        props = {p.key: p.value for p in source.metadata_props}
        return ModelInfo.from_props(props)
    session = load_session(source)
    return ModelInfo.from_props(session.get_modelmeta().custom_metadata_map, source=str(source))


def load_session(path: str | Path, *, threads: int | None = None) -> Any:
    """An ``onnxruntime.InferenceSession`` of an ``.onnx`` file on the CPU.

    Parameters
    ----------
    path : the ``.onnx`` file
    threads : onnxruntime intra-op threads (default: onnxruntime's choice, all cores)

    Raises
    ------
    ValueError
        The file is missing or onnxruntime cannot load it (both name the file).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"ONNX model file {path} does not exist; export one with export.py")
    import onnxruntime

    options = onnxruntime.SessionOptions()
    if threads:
        options.intra_op_num_threads = int(threads)
    try:
        return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as error:  # onnxruntime raises its own exception types
        raise ValueError(f"{path} is not a loadable ONNX model: {error}") from None
