"""The ONNX metadata of an export, built from its training run's :class:`RunInfo`.

This bridge between the run contract (:mod:`deepfusenet.training.run_info`) and the ONNX
metadata (:mod:`deepfusenet.runtime.onnx_metadata`) lives in the export package, the only
place that needs both: the robot runtime never reads ``run.json`` (it reads the metadata), so
``deepfusenet.runtime`` imports nothing from ``deepfusenet.training``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from deepfusenet.runtime.onnx_metadata import ModelInfo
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
    **extra : more string facts to keep (e.g. ``source_model="deepfusenet.keras"``); the run's
        backbone, training precision and data fingerprint are kept too.

    Returns
    -------
    ModelInfo
        With the run's classes, vegetation classes, weights, thermal normalisation and
        ``label_region``.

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
    )
