"""The run contract: what ``RUN/run.json`` holds, written by the trainer, read by everyone else.

``python train.py`` writes one ``run.json`` per run folder (:meth:`RunInfo.write`); export
(``export.py``, :mod:`deepfusenet.export.run_metadata`), the scene masks of a Keras model
(:mod:`deepfusenet.scenes.scene_masks`) and a resumed run read it back (:meth:`RunInfo.read`),
so the file has one reader that knows every field and says which file is wrong and why.

Format versions:

- 1: every ``run.json`` written so far. Files written before ``format_version`` and
  ``label_region`` existed have neither key; they are read as version 1 with ``label_region`` =
  ``None`` (the model was labelled by whole windows). The ``segment_*`` keys (the dense
  segmenter of the ``segment`` stage) were added later in version 1; files without them are read
  with every ``segment_*`` = ``None`` (no segmenter). ``registration`` (the ``reg.json`` the
  segmenter was trained with) came later still; files without it read ``None`` (no warp).
  ``segment_arch`` (``--segmenter-arch``) came after that; a file with a segmenter but without
  it read ``None``, which is the VGG16 segmenter (:attr:`RunInfo.segmenter_arch`).

This module imports no TensorFlow or Keras (only the standard library and
:mod:`preprocessing.atomic_io`), so reading a run folder costs no TensorFlow start-up.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from preprocessing.atomic_io import write_json_atomic

RUN_FILE = "run.json"
FORMAT_VERSION = 1
_REQUIRED = ("classes", "vegetation_classes", "image_size")
_OPTIONAL_TEXT = (
    "backbone",
    "weights",
    "weights_requested",
    "thermal_normalisation",
    "data",
    "data_fingerprint",
    "precision",
    "keras_version",
    "segment_precision",
    "segment_scenes",
    "precision_requested",
    "segment_precision_requested",
    "segment_arch",
)
#: ``--segmenter-arch`` values (the one home of the names; TensorFlow-free, so train.py's parser
#: can import it): ``vgg16`` (:func:`deepfusenet.models.segmenter.build_segmenter`) and ``compact``
#: (:func:`deepfusenet.models.compact_segmenter.build_compact_segmenter`)
SEGMENTER_ARCHS = ("vgg16", "compact")
SEGMENT_SPLITS = ("train", "val", "test")
SEGMENT_FIELDS = (
    "segment_threshold",
    "segment_arch",
    "segment_crop",
    "segment_modality_dropout",
    "segment_precision",
    "segment_precision_requested",
    "segment_scenes",
    "segment_split",
    # the segment stage is the one that reads scenes through a registration
    "registration",
)
_MISSING_HINT = "it is written by `python train.py --out RUN` into the run folder"


class RunInfoError(ValueError):
    """A ``run.json`` is missing or malformed; the message names the file and what is wrong."""


@dataclass(frozen=True)
class RunInfo:
    """The facts of one training run that later commands need (the contents of ``run.json``).

    Attributes
    ----------
    classes : class names in the order of every model's output columns
    vegetation_classes : the classes whose probabilities add up to "vegetation" (a subset of
        ``classes``, in ``classes`` order)
    image_size : side ``S`` of the square model inputs, pixels
    backbone : conv base of each stream (``vgg16``, ``resnet50``, ...)
    weights : what the conv bases were initialised from (``imagenet``, ``none`` or a file path)
    weights_requested : what ``--weights`` asked for (``auto``, ``imagenet``, ``none`` or a path);
        ``auto`` resolves to ``imagenet`` or, when ImageNet is unavailable, ``none``. ``None`` in
        files written before the field existed (then ``weights`` was also what was asked for).
    thermal_normalisation : ``preprocessing.image_io.THERMAL_NORMALISATION`` of the run
    data : the dataset root the run was trained on (absolute path as written by the trainer)
    data_fingerprint : :func:`deepfusenet.data.dataset.fingerprint` of that dataset
    precision : training compute precision, ``fp32`` or ``bf16``
    precision_requested : what ``--precision`` asked for (``auto``, ``fp32`` or ``bf16``; ``auto``
        is bf16 on CPUs with AMX, :mod:`deepfusenet.training.precision`); ``None`` in files
        written before the field existed
    recipe : the training recipe of the patch stages as resolved
        (:meth:`deepfusenet.training.recipe.Recipe.to_dict`: its name, every fit's optimizer,
        rates, epochs, batch size, ..., and ``sources``, the options that overrode the recipe);
        ``None`` in files written before recipes (they trained the ``legacy`` recipe)
    seed : the run's random seed
    stages : the stages the run was asked for, in order
    keras_version : the Keras version that trained the models
    label_region : side, in scene pixels, of the window centre whose pixels labelled each
        training window (``patches.json`` of a scene-built dataset); ``None`` when whole windows
        were labelled (plants18 data, or scenes built without ``--label-region``). Scene masks
        pool a window's probability over the same centre.
    segment_threshold : the dense segmenter's operating threshold (``probability > threshold`` =
        vegetation), chosen on the validation scenes (highest pooled IoU); ``None`` when the run
        has no finished ``segment`` stage. Every consumer of ``segmenter.keras`` uses it.
    segment_arch : the segmenter's architecture (``--segmenter-arch``, one of
        :data:`SEGMENTER_ARCHS`); ``None`` in files from before the option (VGG16)
    segment_crop : side, pixels, of the square training crops of the segmenter (the frames
        themselves are used at their stored resolution, scale 1)
    segment_modality_dropout : chance in [0, 1] that a training crop lost one stream
    segment_precision : the segmenter's training precision, ``fp32`` or ``bf16``
    segment_precision_requested : what ``--segment-precision`` asked for (``auto``, ``fp32`` or
        ``bf16``); ``None`` in files from before ``auto``
    segment_scenes : the scene folder it was trained on (absolute path)
    segment_split : scene names per split, ``{"train": [...], "val": [...], "test": [...]}``
    registration : the contents of the ``reg.json`` (``python -m preprocessing.register``) whose
        warp aligned every thermal frame onto its visual frame before the segmenter saw it;
        ``None``: the frames as stored. Export copies it into the ONNX metadata, so the runtime
        applies the same warp.
    stage_precisions : ``{stage: "fp32" | "bf16"}`` the precision each stage trained (or trains)
        in; a resumed run may change the precision of stages not yet started (``None`` in files
        from before)
    hardware : the CPU the run last ran on (:meth:`deepfusenet.runtime.hardware.Cpu.block`:
        model, class, flags, cores, memory); ``None`` in files from before
    format_version : the ``run.json`` format (:data:`FORMAT_VERSION`; see the module docstring)
    """

    classes: tuple[str, ...]
    vegetation_classes: tuple[str, ...]
    image_size: int
    backbone: str | None = None
    weights: str | None = None
    weights_requested: str | None = None
    thermal_normalisation: str | None = None
    data: str | None = None
    data_fingerprint: str | None = None
    precision: str | None = None
    precision_requested: str | None = None
    recipe: dict[str, Any] | None = None
    seed: int | None = None
    stages: tuple[str, ...] = field(default_factory=tuple)
    keras_version: str | None = None
    label_region: int | None = None
    segment_threshold: float | None = None
    segment_arch: str | None = None
    segment_crop: int | None = None
    segment_modality_dropout: float | None = None
    segment_precision: str | None = None
    segment_precision_requested: str | None = None
    segment_scenes: str | None = None
    segment_split: dict[str, list[str]] | None = None
    registration: dict[str, Any] | None = None
    stage_precisions: dict[str, str] | None = None
    hardware: dict[str, Any] | None = None
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        object.__setattr__(self, "classes", tuple(self.classes))
        object.__setattr__(self, "vegetation_classes", tuple(self.vegetation_classes))
        object.__setattr__(self, "stages", tuple(self.stages))
        if not self.classes:
            raise ValueError("classes is empty; a run has at least one class")
        unknown = [name for name in self.vegetation_classes if name not in self.classes]
        if unknown:
            raise ValueError(
                f"vegetation_classes {unknown} are not among classes {list(self.classes)}"
            )
        if not _is_int(self.image_size) or self.image_size < 1:
            raise ValueError(
                f"image_size must be a positive number of pixels, got {self.image_size!r}"
            )
        if self.label_region is not None and (
            not _is_int(self.label_region) or self.label_region < 1
        ):
            raise ValueError(
                f"label_region must be a positive number of pixels or null, got "
                f"{self.label_region!r}"
            )
        for name in ("segment_threshold", "segment_modality_dropout"):
            value = getattr(self, name)
            if value is not None and not (_is_number(value) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a number in [0, 1] or null, got {value!r}")
        if self.segment_arch is not None and self.segment_arch not in SEGMENTER_ARCHS:
            raise ValueError(
                f"segment_arch must be one of {', '.join(SEGMENTER_ARCHS)} or null, got "
                f"{self.segment_arch!r}"
            )
        if self.segment_crop is not None and (
            not _is_int(self.segment_crop) or self.segment_crop < 1
        ):
            raise ValueError(
                f"segment_crop must be a positive number of pixels or null, got "
                f"{self.segment_crop!r}"
            )
        if self.segment_split is not None:
            if not isinstance(self.segment_split, Mapping) or not all(
                key in SEGMENT_SPLITS and _is_text_list(names)
                for key, names in self.segment_split.items()
            ):
                raise ValueError(
                    f"segment_split must map {'/'.join(SEGMENT_SPLITS)} to lists of scene names "
                    f"or be null, got {self.segment_split!r}"
                )
            object.__setattr__(
                self,
                "segment_split",
                {key: list(names) for key, names in self.segment_split.items()},
            )
        if self.registration is not None:
            from preprocessing.registration_file import parse_registration

            parse_registration(self.registration, "run.json registration")
        if self.format_version != FORMAT_VERSION:
            raise ValueError(
                f"format_version {self.format_version!r}: this kit reads run.json format "
                f"{FORMAT_VERSION}; read the run with the kit that wrote it, or train it again"
            )

    @property
    def segmenter_arch(self) -> str | None:
        """The segmenter's architecture: ``segment_arch``, ``vgg16`` for a segmenter trained before
        the option, ``None`` without a segmenter."""
        if self.segment_threshold is None:
            return None
        return self.segment_arch or "vgg16"

    # ----------------------------------------------------------------------------- dict <-> file
    def to_dict(self) -> dict[str, Any]:
        """The JSON object written to ``run.json`` (``format_version`` first).

        Every field; the ``segment_*`` fields only when the run has a segmenter
        (``segment_threshold`` set) and ``weights_requested`` only when set, so a run without
        them writes the keys it always wrote.
        """
        values = asdict(self)
        if self.segment_threshold is None:
            # a run without a segmenter writes the keys it always wrote
            # (a registration stays: a window classifier's windows may have been cut with one)
            values = {
                key: value
                for key, value in values.items()
                if key not in SEGMENT_FIELDS or key == "registration"
            }
        if values.get("registration", 0) is None:
            del values["registration"]  # the keys a run without a warp always wrote
        for key in (
            "weights_requested",
            "precision_requested",
            "recipe",
            "segment_precision_requested",
            "segment_arch",
            "stage_precisions",
            "hardware",
        ):
            if key in values and values[key] is None:
                del values[key]  # a run from before the field writes what it wrote
        ordered = {"format_version": values.pop("format_version"), **values}
        for key in ("classes", "vegetation_classes", "stages"):
            ordered[key] = list(ordered[key])
        return ordered

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], source: str = RUN_FILE) -> RunInfo:
        """Parse the JSON object of a ``run.json``, checking every field's type.

        Parameters
        ----------
        values : the parsed JSON object
        source : the file it came from, named in every error

        Raises
        ------
        RunInfoError
            Not an object, a required key missing (``classes``, ``vegetation_classes``,
            ``image_size``), an unknown key, a value of the wrong type, or a format version this
            kit does not read; the message names ``source``.
        """
        if not isinstance(values, Mapping):
            raise RunInfoError(
                f"{source} must hold a JSON object, got {type(values).__name__}; {_MISSING_HINT}"
            )
        missing = [key for key in _REQUIRED if key not in values]
        if missing:
            raise RunInfoError(
                f"{source} lacks {missing}; it must be a run folder's run.json ({_MISSING_HINT})"
            )
        known = {item.name for item in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise RunInfoError(
                f"{source} has unknown keys {unknown}; run.json format {FORMAT_VERSION} has "
                f"{sorted(known)}"
            )
        problems = []
        for key in ("classes", "vegetation_classes", "stages"):
            if key in values and not _is_text_list(values[key]):
                problems.append(f"{key} must be a list of names, got {values[key]!r}")
        for key in _OPTIONAL_TEXT:
            if values.get(key) is not None and not isinstance(values[key], str):
                problems.append(f"{key} must be text or null, got {values[key]!r}")
        if values.get("segment_threshold") is not None and not _is_number(
            values["segment_threshold"]
        ):
            problems.append(
                f"segment_threshold must be a number, got {values['segment_threshold']!r}"
            )
        for key in ("image_size", "seed", "label_region", "segment_crop", "format_version"):
            if values.get(key) is not None and not _is_int(values[key]):
                problems.append(f"{key} must be an integer, got {values[key]!r}")
        for key in ("recipe", "hardware"):
            if values.get(key) is not None and not isinstance(values[key], Mapping):
                problems.append(f"{key} must be an object or null, got {values[key]!r}")
        precisions = values.get("stage_precisions")
        if precisions is not None and not (
            isinstance(precisions, Mapping)
            and all(isinstance(value, str) for value in precisions.values())
        ):
            problems.append(
                f"stage_precisions must map stage names to fp32/bf16 or be null, got {precisions!r}"
            )
        if problems:
            raise RunInfoError(f"{source}: {'; '.join(problems)}")
        # files written before format_version existed are version 1 (module docstring)
        parsed = {"format_version": 1, **values}
        try:
            return cls(**parsed)
        except ValueError as error:
            raise RunInfoError(f"{source}: {error}") from None

    def write(self, path: str | Path) -> Path:
        """Write ``run.json`` atomically (indented JSON); returns ``path``."""
        return write_json_atomic(path, self.to_dict(), indent=2, allow_nan=False)

    @classmethod
    def read(cls, path: str | Path, *, missing_hint: str = _MISSING_HINT) -> RunInfo:
        """Read and check a ``run.json``.

        Parameters
        ----------
        path : the ``run.json`` file
        missing_hint : what to do when it does not exist (ends the error message)

        Raises
        ------
        RunInfoError
            The file is missing (``"<path> not found: <missing_hint>"``), is not readable JSON,
            or does not hold a valid run (see :meth:`from_dict`); the message names ``path``.
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise RunInfoError(f"{path} not found: {missing_hint}") from None
        except OSError as error:
            raise RunInfoError(f"{path} is not readable: {error}") from None
        try:
            values = json.loads(text)
        except json.JSONDecodeError as error:
            raise RunInfoError(f"{path} is not readable JSON: {error}") from None
        return cls.from_dict(values, source=str(path))


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_text_list(value: Any) -> bool:
    return (
        isinstance(value, Sequence)
        and not isinstance(value, str)
        and all(isinstance(item, str) for item in value)
    )
