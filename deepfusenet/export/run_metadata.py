"""The ONNX metadata of an export, built from its training run's :class:`RunInfo`.

This bridge between the run contract (:mod:`deepfusenet.training.run_info`) and the ONNX
metadata (:mod:`deepfusenet.runtime.onnx_metadata`) lives in the export package, the only
place that needs both: the robot runtime never reads ``run.json`` (it reads the metadata), so
``deepfusenet.runtime`` imports nothing from ``deepfusenet.training``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from deepfusenet.runtime.onnx_metadata import SEGMENTER_KIND, ModelInfo
from deepfusenet.training.run_info import RUN_FILE, RunInfo
from preprocessing.image_io import THERMAL_NORMALISATION


def info_from_run(
    run: RunInfo,
    *,
    model_kind: str,
    inputs: Sequence[str],
    output: str,
    image_size: int,
    versions: Mapping[str, str] | None = None,
    source: str = RUN_FILE,
    dense: Mapping[str, Any] | None = None,
    **extra: str,
) -> ModelInfo:
    """Build a :class:`~deepfusenet.runtime.onnx_metadata.ModelInfo` from a training run.

    Parameters
    ----------
    run : the run's ``run.json`` (:meth:`RunInfo.read`); its ``weights`` must be known. A run
        without ``thermal_normalisation`` gets this kit's
        ``preprocessing.image_io.THERMAL_NORMALISATION``.
    model_kind, inputs, output : see :class:`~deepfusenet.runtime.onnx_metadata.ModelInfo`
    image_size : the exported model's input side, pixels; must equal ``run.image_size``
    versions : library versions (``deepfusenet.export.onnx_export.library_versions``)
    source : name used in error messages (the ``run.json`` path)
    dense : a segmenter's fields of ModelInfo (``dense_output``, ``threshold``, ...;
        :func:`segmenter_info_from_run`), else None
    **extra : more string facts to keep (e.g. ``source_model="deepfusenet.keras"``); the run's
        backbone, training precision and data fingerprint are kept too.

    Returns
    -------
    ModelInfo
        With the run's classes, vegetation classes, weights, thermal normalisation,
        ``label_region`` and ``registration`` (the warp its frames were aligned with).

    Raises
    ------
    ValueError
        ``weights`` is missing or the image size disagrees with the model's.
    """
    if run.weights is None:
        raise ValueError(f"{source} lacks ['weights']; it must be a run folder's run.json")
    if run.image_size != int(image_size):
        raise ValueError(
            f"{source} says image_size {run.image_size} but the model takes "
            f"{image_size}x{image_size} inputs; is this run.json from the same run as the model?"
        )
    facts = {"backbone": run.backbone, "trained_precision": run.precision}
    facts["data_fingerprint"] = run.data_fingerprint
    facts.update(extra)
    return ModelInfo(
        model_kind=model_kind,
        classes=run.classes,
        vegetation_classes=run.vegetation_classes,
        inputs=tuple(inputs),
        output=output,
        image_size=int(image_size),
        thermal_normalisation=run.thermal_normalisation or THERMAL_NORMALISATION,
        weights=run.weights,
        versions=dict(versions or {}),
        extra={key: str(value) for key, value in facts.items() if value is not None},
        label_region=run.label_region,
        registration=run.registration,
        **dict(dense or {}),
    )


def segmenter_info_from_run(
    run: RunInfo,
    *,
    channels: int,
    output: str,
    versions: Mapping[str, str] | None = None,
    source: str = RUN_FILE,
    **extra: str,
) -> ModelInfo:
    """The :class:`~deepfusenet.runtime.onnx_metadata.ModelInfo` of a dense segmenter's export.

    Parameters
    ----------
    run : the run's ``run.json``; it must hold ``segment_threshold`` (the operating threshold
        the segment stage chose on the validation scenes); ``segment_modality_dropout`` (the
        training probability) is recorded when present
    channels : the output's channels: 1 (sigmoid vegetation probability) or ``len(run.classes)``
        (softmax over the classes)
    output : the ONNX output name (``vegetation`` or ``classes``)
    versions, source, **extra : as :func:`info_from_run`

    Returns
    -------
    ModelInfo
        ``model_kind`` ``segmenter``, inputs ``visual`` and ``thermal`` of any size,
        ``image_size`` the run's ``image_size`` (a segmenter takes any frame size; its training
        crop is kept as ``extra['training_crop']``), ``dense_output``, ``threshold``,
        ``missing_stream_pixel`` (:func:`deepfusenet.data.modality_dropout.missing_stream_frame`:
        the pixel modality dropout wrote, stored as numbers so the runtime needs no TensorFlow)
        and ``modality_dropout``; ``segmenter_arch`` (run.json ``segment_arch``, ``vgg16`` for a
        run from before it); ``weights`` ``none`` for the compact segmenter (trained from scratch,
        whatever the run's patch stages started from).

    Raises
    ------
    ValueError
        ``segment_threshold`` or ``weights`` missing, or an output whose channels match neither
        a binary mask nor the run's classes.
    """
    from deepfusenet.data.modality_dropout import missing_stream_frame

    threshold = run.segment_threshold
    if threshold is None:
        raise ValueError(
            f"{source} has no 'segment_threshold': the segmenter's operating threshold is chosen "
            "on the validation scenes by the segment stage of `python train.py`, which writes it "
            "into run.json; export the segmenter of such a run"
        )
    if int(channels) == 1:
        dense_output = "vegetation_probability"
    elif int(channels) == len(run.classes):
        dense_output = "class_probabilities"
    else:
        raise ValueError(
            f"the segmenter has {channels} output channels but {source} lists "
            f"{len(run.classes)} classes {list(run.classes)}; expected 1 (binary) or one per class"
        )
    dropout = run.segment_modality_dropout
    dense = {
        "dense_output": dense_output,
        "threshold": float(threshold),
        "missing_stream_pixel": tuple(float(v) for v in missing_stream_frame(1, 1)[0, 0]),
        "modality_dropout": None if dropout is None else float(dropout),
        "segmenter_arch": run.segmenter_arch,
    }
    info = info_from_run(
        run,
        model_kind=SEGMENTER_KIND,
        inputs=("visual", "thermal"),
        output=output,
        image_size=run.image_size,
        versions=versions,
        source=source,
        dense=dense,
        **({"training_crop": str(run.segment_crop)} if run.segment_crop else {}),
        **extra,
    )
    if run.segmenter_arch == "compact":
        info = replace(info, weights="none")
    return info
