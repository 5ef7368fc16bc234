"""The kit's Table 24: DeepFuseNet masks against MNDVI and TRF on the same pixels.

For every scene of a scene-layout folder (``visual/``, ``ir/``, ``masks/``) the three methods make a
vegetation mask of the same pixels:

- ``mndvi``: :func:`preprocessing.trf.mndvi_mask` (its automatic threshold) on the red channel and
  the IR frame; its score for the ROC curve is :func:`preprocessing.indices.mndvi`. With a
  near-infrared IR band this index is the classical NDVI. ``--index-threshold T`` adds a row for
  the index at a fixed threshold (``index > T``, e.g. the classical NDVI > 0.3).
- ``trf``: :func:`preprocessing.trf.trf_mask` (MNDVI mask fused with the thermal region); its ROC
  points are the intersection and union fusions.
- ``deepfusenet``: :func:`deepfusenet.scenes.scene_masks.vegetation_probability_map` of the run's model,
  ``probability > --threshold``; its ROC curve runs over the probability (when the run has a
  window classifier).
- ``ndvi_fitted``, ``dvi_fitted`` (``--fit-thresholds-on TRAIN_SCENES``): NDVI (MNDVI on thermal
  scenes) and DVI with the thresholds of highest pooled IoU on those training scenes
  (:func:`preprocessing.threshold_fit.fit_index_thresholds`); the thresholds and the folder are
  recorded as ``fitted_thresholds`` in ``table.json``.
- ``segmenter``, ``segmenter_thermal_missing``, ``segmenter_visual_missing``: the dense segmenter
  (``RUN/segmenter.keras`` or ``--segmenter`` .keras/.onnx; threshold from run.json
  ``segment_threshold`` / the ONNX metadata, ``--segment-threshold`` or chosen on
  ``--segment-val-scenes``) with both streams, and with one stream fed
  :func:`deepfusenet.data.modality_dropout.missing_stream_frame` ("camera down", what modality
  dropout trains with). ``segmenter_check`` says whether its IoU is above every other row's.

``--registration reg.json`` (``python -m preprocessing.register``) warps every IR frame onto its
visual frame first (:func:`preprocessing.registration_file.load_registered_scene`, the
``--segment-val-scenes`` too), for every method alike; ``table.json`` records it under
``settings.registration``.

The IR frame is read once with :func:`preprocessing.image_io.read_thermal` (the kit's thermal
normalisation) and given to all methods. Written to ``--out`` (default ``RUN/compare``):
``table.md`` and ``table.json`` (pooled TPR, FPR, precision, IoU, F1, FP/TP per method, the
per-scene mean / std / min / max, seconds per frame, and whether the thesis's ordering holds),
``roc.png``, ``overlays/<scene>.png`` (green = TP, red = FP, blue = FN).

CLI::

    python -m deepfusenet.scenes.compare --run RUN --scenes DIR [--out DIR]
        [--segmenter PATH --segment-threshold P | --segment-val-scenes DIR]
        [--fit-thresholds-on TRAIN_SCENES] [--registration reg.json]
    python train.py --compare RUN --scenes DIR [--out DIR ...]  (delegates here)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from deepfusenet.runtime.windowed_inference import progress, resolve_label_region, resolve_windows
from deepfusenet.scenes.scene_masks import (
    MODEL_FILE,
    WindowClassifier,
    add_windowing_options,
    load_classifier,
    vegetation_probability_map,
)
from deepfusenet.training.run_folder import json_safe
from preprocessing import indices, metrics, threshold_fit, trf
from preprocessing.atomic_io import write_json_atomic, write_text_atomic
from preprocessing.image_io import thermal_to_rgb
from preprocessing.input_checks import grey_visual_warning
from preprocessing.registration_file import Registration, load_registered_scene, read_registration
from preprocessing.scene_io import discover_scenes, load_scene, overlay, write_png

METRICS = metrics.METRIC_NAMES
OVERLAY_HEIGHT = 240
#: Camera conditions the segmenter is scored under: condition -> the stream that is down.
STREAM_CONDITIONS = {"both": None, "thermal_missing": "thermal", "visual_missing": "visual"}


def segmenter_inputs(
    visual: np.ndarray, thermal: np.ndarray, missing: str | None = None
) -> dict[str, np.ndarray]:
    """The segmenter's inputs for one frame pair, with one stream down if ``missing`` says so.

    Parameters
    ----------
    visual : (H, W, 3) uint8 or float 0-255 RGB
    thermal : (H, W) float32 0-255 (the kit's thermal normalisation) or (H, W, 3)
    missing : None, ``"visual"`` or ``"thermal"``: that stream is fed
        :func:`deepfusenet.data.modality_dropout.missing_stream_frame`, exactly what modality
        dropout wrote in training ("camera down")

    Returns
    -------
    dict ``visual``, ``thermal``: (1, H, W, 3) float32 raw 0-255 pixels.
    """
    from deepfusenet.data.modality_dropout import missing_stream_frame

    if missing not in (None, "visual", "thermal"):
        raise ValueError(f"missing={missing!r}: expected None, 'visual' or 'thermal'")
    thermal = np.asarray(thermal, np.float32)
    frames = {
        "visual": np.asarray(visual, np.float32),
        "thermal": thermal_to_rgb(thermal) if thermal.ndim == 2 else thermal,
    }
    if missing is not None:
        frames[missing] = missing_stream_frame(*frames[missing].shape[:2])
    return {name: frame[None] for name, frame in frames.items()}


SEGMENTER_FILE = "segmenter.keras"
ONNX_THRESHOLD_KEY = "deepfusenet.threshold"


@dataclass
class Segmenter:
    """A dense segmenter, whatever its format, and its operating threshold.

    Attributes
    ----------
    predict : callable (inputs of :func:`segmenter_inputs`) -> (H, W) float32 vegetation
        probability
    threshold : operating point, ``probability > threshold`` = vegetation (None: not known yet)
    source : where the model came from (for reports)
    threshold_source : where the threshold came from (``run.json``, ONNX metadata, ...)
    """

    predict: Callable[[dict[str, np.ndarray]], np.ndarray]
    threshold: float | None
    source: str
    threshold_source: str = "unknown"


def _run_segment_threshold(run_json: Path) -> float | None:
    if not run_json.is_file():
        return None
    from deepfusenet.training.run_info import RunInfo

    return RunInfo.read(run_json).segment_threshold


def load_segmenter(path: str | Path) -> Segmenter:
    """A segmenter from a run folder (``RUN/segmenter.keras``), a ``.keras`` or an ``.onnx`` file.

    The threshold comes from the run folder's ``run.json`` (``segment_threshold``) or from the
    ONNX metadata (``deepfusenet.threshold``); None when neither has it (choose one on
    validation scenes with :func:`choose_segmenter_threshold`).

    Raises
    ------
    ValueError
        The path does not exist or is of another kind (named).
    """
    path = Path(path)
    if path.is_dir():
        path = path / SEGMENTER_FILE
    if not path.is_file():
        raise ValueError(
            f"segmenter {path} does not exist; give a run folder with {SEGMENTER_FILE}, a .keras "
            "or an exported .onnx segmenter"
        )
    if path.suffix == ".keras":
        import deepfusenet.models.segmenter  # noqa: F401  (registers the custom layers)
        from deepfusenet.models.model_io import load_model

        model = load_model(path, compile=False)

        def predict(inputs: dict[str, np.ndarray]) -> np.ndarray:
            return np.asarray(model.predict_on_batch(inputs), np.float32)[0, ..., 0]

        threshold = _run_segment_threshold(path.parent / "run.json")
        return Segmenter(predict, threshold, str(path), f"{path.parent / 'run.json'}")
    if path.suffix == ".onnx":
        from deepfusenet.runtime.dense_inference import DenseRuntime

        # the robot's dense path, so compare scores the masks the robot would draw
        runtime = DenseRuntime(path)

        def predict(inputs: dict[str, np.ndarray]) -> np.ndarray:
            return runtime.probability_map(inputs["visual"][0], inputs["thermal"][0])

        threshold = runtime.info.threshold
        return Segmenter(predict, threshold, str(path), f"{path} metadata {ONNX_THRESHOLD_KEY}")
    raise ValueError(f"segmenter {path} is neither a run folder, a .keras file nor an .onnx file")


def _load(scene, registration: Registration | None):
    return load_scene(scene) if registration is None else load_registered_scene(scene, registration)


def choose_segmenter_threshold(
    segmenter: Segmenter, val_scenes: str | Path, registration: Registration | None = None
) -> Segmenter:
    """``segmenter`` with the threshold of highest pooled IoU on the scenes of ``val_scenes``
    (aligned by ``registration`` when given).

    The grid and the rule are the segment stage's
    (:func:`deepfusenet.training.segment_stage.choose_threshold`); pass validation scenes, never
    the scenes the comparison scores.
    """
    from deepfusenet.training.segment_stage import choose_threshold

    probabilities, truths = [], []
    for scene in discover_scenes(val_scenes, require_masks=True):
        loaded = _load(scene, registration)
        probabilities.append(segmenter.predict(segmenter_inputs(loaded.visual, loaded.ir)))
        truths.append(loaded.mask)
    chosen = choose_threshold(probabilities, truths)
    return dataclasses.replace(
        segmenter,
        threshold=chosen["threshold"],
        threshold_source=f"chosen on {Path(val_scenes).resolve()} (val pooled IoU {chosen['iou']:.4f})",
    )


def _spread(per_scene: list[dict]) -> dict[str, dict[str, float]]:
    spread = {}
    for name in METRICS:
        values = np.array([row[name] for row in per_scene], dtype=np.float64)
        finite = values[np.isfinite(values)]
        if finite.size:
            spread[name] = {
                "mean": float(finite.mean()),
                "std": float(finite.std()),
                "min": float(finite.min()),
                "max": float(finite.max()),
                "n": int(finite.size),
            }
        else:
            spread[name] = {
                "mean": math.nan,
                "std": math.nan,
                "min": math.nan,
                "max": math.nan,
                "n": 0,
            }
    return spread


def _timed(function, *args, **kwargs):
    started = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - started


def _labelled(panel: np.ndarray, text: str) -> np.ndarray:
    scale = OVERLAY_HEIGHT / panel.shape[0]
    size = (max(1, int(round(panel.shape[1] * scale))), OVERLAY_HEIGHT)
    panel = cv2.resize(panel, size, interpolation=cv2.INTER_NEAREST)
    cv2.putText(panel, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(
        panel, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA
    )
    return panel


def best_fpr_at_tpr(roc: dict, min_tpr: float) -> dict[str, float]:
    """The lowest FPR of a ROC curve among its points with TPR >= ``min_tpr`` (nan when none).

    Returns
    -------
    dict ``fpr``, ``tpr``, ``threshold`` of that point.
    """
    tpr, fpr = np.asarray(roc["tpr"]), np.asarray(roc["fpr"])
    ok = np.isfinite(tpr) & np.isfinite(fpr) & (tpr >= min_tpr)
    if not ok.any():
        return {"fpr": math.nan, "tpr": math.nan, "threshold": math.nan}
    index = np.flatnonzero(ok)[np.argmin(fpr[ok])]
    return {
        "fpr": float(fpr[index]),
        "tpr": float(tpr[index]),
        "threshold": float(roc["thresholds"][index]),
    }


def _index_label(name: str, index_name: str, fit: dict, source: str) -> str:
    shown = {"ndvi": index_name, "dvi": "DVI"}[name]
    return f"{shown} > {fit['threshold']:.4f} (fitted on {source})"


def _short_source(source: str) -> str:
    parts = Path(source).parts
    return "/".join(parts[-2:]) if len(parts) > 1 else source


def compare_scenes(
    classifier: WindowClassifier | None,
    scenes_root: str | Path,
    out: str | Path,
    *,
    window: int | None = None,
    stride: int | None = None,
    threshold: float = 0.5,
    batch_size: int = 32,
    label_region: int | None = None,
    index_threshold: float | None = None,
    index_name: str = "MNDVI",
    time_of_day: str = "day",
    fusion: str = "intersection",
    n_overlays: int = 3,
    show_progress: bool | None = None,
    segmenter: Segmenter | None = None,
    fitted_thresholds: dict | None = None,
    registration: Registration | None = None,
) -> dict:
    """Run MNDVI, TRF, DeepFuseNet and the segmenter on the scenes and write the comparison.

    Parameters
    ----------
    classifier : the window classifier (:func:`deepfusenet.scenes.scene_masks.load_classifier`),
        or None when the run has only a segmenter
    scenes_root : scene-layout folder with masks
    out : output folder
    window, stride, batch_size, label_region : DeepFuseNet windowing (see
        ``vegetation_probability_map``; the label region defaults to the model's own)
    threshold : DeepFuseNet operating point, ``probability > threshold``
    index_threshold : also report ``index > index_threshold`` (None: no such row)
    index_name : what to call the index (``NDVI`` when the IR band is near-infrared)
    time_of_day, fusion : TRF settings (``day|night|auto``; ``intersection|union``)
    n_overlays : scenes drawn side by side (the first ones by name)
    segmenter : the dense segmenter (:func:`load_segmenter`) with its threshold, or None; it is
        scored with both streams, with the thermal stream zeroed and with the visual stream
        zeroed (:data:`STREAM_CONDITIONS`)
    fitted_thresholds : :func:`preprocessing.threshold_fit.fit_index_thresholds` of the training
        scenes: adds ``ndvi_fitted`` and ``dvi_fitted`` rows; recorded in ``table.json``
    registration : warp each IR frame onto its visual frame before every method
        (:func:`preprocessing.registration_file.read_registration`); None: the frames as stored

    Returns
    -------
    the dict written to ``table.json``.

    Raises
    ------
    ValueError
        Bad scenes or settings (named), neither a classifier nor a segmenter, or a segmenter
        without a threshold.
    """
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"--threshold {threshold} must be a probability in [0, 1]")
    if fusion not in ("intersection", "union") or time_of_day not in ("day", "night", "auto"):
        raise ValueError(
            f"--fusion {fusion!r} must be intersection|union and --time-of-day {time_of_day!r} day|night|auto"
        )
    if classifier is None and segmenter is None:
        raise ValueError("nothing to compare: give a window classifier, a segmenter or both")
    if segmenter is not None and (
        segmenter.threshold is None or not 0.0 <= segmenter.threshold <= 1.0
    ):
        raise ValueError(
            f"segmenter {segmenter.source} has threshold {segmenter.threshold!r} "
            f"({segmenter.threshold_source}); pass --segment-threshold P or --segment-val-scenes "
            "DIR (validation scenes, not the scored ones) to choose one"
        )
    if classifier is not None:
        used_window, used_stride = resolve_windows(classifier.image_size, window, stride)
    scenes = discover_scenes(scenes_root, require_masks=True)
    out = Path(out)
    fitted = (fitted_thresholds or {}).get("indices", {})
    methods = (
        ["mndvi"]
        + (["index_fixed"] if index_threshold is not None else [])
        + [f"{name}_fitted" for name in fitted]
        + ["trf"]
        + (["deepfusenet"] if classifier is not None else [])
        + (
            [f"segmenter{'' if c == 'both' else '_' + c}" for c in STREAM_CONDITIONS]
            if segmenter is not None
            else []
        )
    )
    labels = {
        "mndvi": f"{index_name} (automatic threshold)",
        "index_fixed": f"{index_name} > {index_threshold} (fixed)",
        "trf": f"TRF ({fusion})",
        "deepfusenet": f"DeepFuseNet (p > {threshold})",
    }
    for name, fit in fitted.items():
        labels[f"{name}_fitted"] = _index_label(
            name, index_name, fit, _short_source(fitted_thresholds["source"])
        )
    if segmenter is not None:
        shown = f"segmenter (p > {segmenter.threshold:.2f})"
        labels["segmenter"] = shown
        labels["segmenter_thermal_missing"] = f"{shown}, thermal stream zeroed"
        labels["segmenter_visual_missing"] = f"{shown}, visual stream zeroed"
    other_fusion = "union" if fusion == "intersection" else "intersection"
    preds = {m: [] for m in methods}
    seconds = {m: [] for m in methods}
    truths, index_scores, probabilities, trf_other, segment_scores = [], [], [], [], []
    warnings: dict[str, str] = {}  # frames valid as files but wrong for a method
    for number, scene in enumerate(progress(scenes, len(scenes), "compare", enabled=show_progress)):
        loaded = _load(scene, registration)
        visual, thermal, truth = loaded.visual, loaded.ir, loaded.mask
        grey = grey_visual_warning(visual)
        if grey is not None:
            warnings[scene.name] = f"visual frame {scene.visual}: {grey}"
            print(f"warning: {warnings[scene.name]}", file=sys.stderr)
        red = visual[:, :, 0]
        truths.append(truth)
        mask, spent = _timed(trf.mndvi_mask, visual, thermal)
        preds["mndvi"].append(np.asarray(mask, dtype=bool))
        seconds["mndvi"].append(spent)
        score, spent = _timed(indices.mndvi, red, thermal)
        index_scores.append(score)
        if index_threshold is not None:
            preds["index_fixed"].append(score > index_threshold)
            seconds["index_fixed"].append(spent)
        for name, fit in fitted.items():
            value, spent = _timed(threshold_fit.index_score, name, visual, thermal)
            preds[f"{name}_fitted"].append(value > fit["threshold"])
            seconds[f"{name}_fitted"].append(spent)
        mask, spent = _timed(trf.trf_mask, visual, thermal, fusion=fusion, time_of_day=time_of_day)
        preds["trf"].append(np.asarray(mask, dtype=bool))
        seconds["trf"].append(spent)
        trf_other.append(
            np.asarray(
                trf.trf_mask(visual, thermal, fusion=other_fusion, time_of_day=time_of_day),
                dtype=bool,
            )
        )
        if classifier is not None:
            probability, spent = _timed(
                vegetation_probability_map,
                classifier,
                visual,
                thermal,
                window=window,
                stride=stride,
                batch_size=batch_size,
                label_region=label_region,
            )
            probabilities.append(probability)
            preds["deepfusenet"].append(probability > threshold)
            seconds["deepfusenet"].append(spent)
        if segmenter is not None:
            for condition, missing in STREAM_CONDITIONS.items():
                method = f"segmenter{'' if condition == 'both' else '_' + condition}"
                inputs = segmenter_inputs(visual, thermal, missing)
                probability, spent = _timed(segmenter.predict, inputs)
                if missing is None:
                    segment_scores.append(probability)
                preds[method].append(probability > segmenter.threshold)
                seconds[method].append(spent)
        if number < n_overlays:
            panels = [
                _labelled(visual, scene.name),
                _labelled(
                    np.repeat(np.clip(thermal, 0, 255).astype(np.uint8)[:, :, None], 3, axis=2),
                    "IR",
                ),
                _labelled(overlay(visual, None, truth), "truth"),
            ]
            panels += [_labelled(overlay(visual, preds[m][-1], truth), labels[m]) for m in methods]
            write_png(out / "overlays" / f"{scene.name}.png", np.concatenate(panels, axis=1))

    table = {}
    for method in methods:
        pooled = metrics.pooled_metrics(preds[method], truths)
        per_scene = metrics.per_image_metrics(preds[method], truths)
        times = np.array(seconds[method])
        table[method] = {
            "label": labels[method],
            "pooled": pooled,
            "per_scene_spread": _spread(per_scene),
            "per_scene": {scene.name: row for scene, row in zip(scenes, per_scene, strict=True)},
            "seconds_per_frame": {"mean": float(times.mean()), "median": float(np.median(times))},
        }
    curve_keys = ("thresholds", "tpr", "fpr", "auc")
    roc_index = metrics.roc_curve(index_scores, truths, thresholds=np.linspace(-1.0, 1.0, 401))
    trf_points = {
        fusion: table["trf"]["pooled"],
        other_fusion: metrics.pooled_metrics(trf_other, truths),
    }
    roc = {
        "index": {k: roc_index[k] for k in curve_keys},
        "trf_points": {k: {"tpr": v["tpr"], "fpr": v["fpr"]} for k, v in trf_points.items()},
    }
    ordering = None
    if classifier is not None:
        roc_deep = metrics.roc_curve(probabilities, truths, thresholds=np.linspace(0.0, 1.0, 201))
        roc["deepfusenet"] = {k: roc_deep[k] for k in curve_keys}
        deep, trf_row, mndvi_row = (table[m]["pooled"] for m in ("deepfusenet", "trf", "mndvi"))
        baseline_fpr = min(trf_row["fpr"], mndvi_row["fpr"])
        on_roc = best_fpr_at_tpr(roc_deep, trf_row["tpr"])
        ordering = {
            "claim": "DeepFuseNet has a lower FPR than MNDVI and TRF at a TPR no lower than TRF's",
            "at_operating_point": bool(
                deep["tpr"] >= trf_row["tpr"] and deep["fpr"] < baseline_fpr
            ),
            "deepfusenet_on_roc_at_trf_tpr": on_roc,
            "on_roc": bool(np.isfinite(on_roc["fpr"]) and on_roc["fpr"] < baseline_fpr),
            "note": "at_operating_point uses the fixed --threshold; on_roc picks the threshold on these same scenes (an oracle choice, not a fair operating point)",
        }
    segmenter_check = None
    if segmenter is not None:
        roc_segment = metrics.roc_curve(
            segment_scores, truths, thresholds=np.linspace(0.0, 1.0, 201)
        )
        roc["segmenter"] = {k: roc_segment[k] for k in curve_keys}
        others = {m: table[m]["pooled"]["iou"] for m in methods if not m.startswith("segmenter")}
        best_other = max(others, key=lambda m: np.nan_to_num(others[m], nan=-1.0))
        iou = table["segmenter"]["pooled"]["iou"]
        segmenter_check = {
            "claim": "the segmenter's pooled IoU (both streams) is above every other method's",
            "iou": iou,
            "best_other": best_other,
            "best_other_iou": others[best_other],
            "holds": bool(iou > others[best_other]),
        }
    settings: dict = {}
    if classifier is not None:
        settings.update(window=used_window, stride=used_stride)
    settings["threshold"] = threshold
    if classifier is not None:
        settings["label_region"] = resolve_label_region(
            used_window, label_region, classifier.label_region
        )
    settings.update(index_threshold=index_threshold, fusion=fusion, time_of_day=time_of_day)
    if classifier is not None:
        settings["image_size"] = classifier.image_size
    if segmenter is not None:
        settings.update(
            segment_threshold=segmenter.threshold,
            segment_threshold_source=segmenter.threshold_source,
        )
    if registration is not None:
        settings["registration"] = registration.summary()
    result = {
        "scenes": str(Path(scenes_root).resolve()),
        "scene_names": [scene.name for scene in scenes],
        "model": classifier.source if classifier is not None else None,
    }
    if segmenter is not None:
        result["segmenter"] = segmenter.source
    result["settings"] = settings
    if fitted_thresholds is not None:
        result["fitted_thresholds"] = fitted_thresholds
    result.update(methods=table, roc=roc, ordering=ordering)
    if segmenter_check is not None:
        result["segmenter_check"] = segmenter_check
    if warnings:
        result["warnings"] = warnings
    write_json_atomic(out / "table.json", json_safe(result, nan_as_text=True), indent=2)
    write_text_atomic(out / "table.md", format_table(result))
    plot_roc(result, out / "roc.png", index_name=index_name)
    return result


def _percent(value: float) -> str:
    return f"{100 * value:.2f}" if math.isfinite(value) else str(value)


def format_table(result: dict) -> str:
    """Markdown: pooled metrics per method (percent, FP/TP as a ratio), per-scene mean +- std, times."""
    models = [f"model `{result['model']}`"] if result.get("model") else []
    if result.get("segmenter"):
        settings = result["settings"]
        models.append(
            f"segmenter `{result['segmenter']}` (threshold {settings['segment_threshold']:.2f}; "
            f"{settings['segment_threshold_source']})"
        )
    lines = [
        f"Scenes: {len(result['scene_names'])} from `{result['scenes']}`; {'; '.join(models)}.",
        "Pooled over all pixels (percent; FP/TP is a ratio); per-scene mean +- std in brackets.",
        "",
        "| method | TPR | FPR | precision | IoU | F1 | FP/TP | s/frame |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in result["methods"].values():
        cells = []
        for name in METRICS:
            pooled, spread = row["pooled"][name], row["per_scene_spread"][name]
            if name == "fp_tp":
                cells.append(f"{pooled:.3f} ({spread['mean']:.3f} +- {spread['std']:.3f})")
            else:
                cells.append(
                    f"{_percent(pooled)} ({_percent(spread['mean'])} +- {_percent(spread['std'])})"
                )
        cells.append(f"{row['seconds_per_frame']['mean']:.3f}")
        lines.append(f"| {row['label']} | " + " | ".join(cells) + " |")
    lines.append("")
    fitted = result.get("fitted_thresholds")
    if fitted:
        shown = ", ".join(
            f"{name} {fit['threshold']:.4f} (IoU {fit['iou']:.4f} there)"
            for name, fit in fitted["indices"].items()
        )
        lines.append(
            f"Fitted thresholds (highest pooled IoU on {len(fitted['scenes'])} scenes of "
            f"`{fitted['source']}`): {shown}."
        )
    ordering = result["ordering"]
    if ordering is not None:
        on_roc = ordering["deepfusenet_on_roc_at_trf_tpr"]
        lines += [
            f"Thesis ordering ({ordering['claim']}): at the operating point: "
            f"{'holds' if ordering['at_operating_point'] else 'does not hold'}; on the ROC curve "
            f"(threshold {on_roc['threshold']:.3f} chosen on these scenes): "
            f"{'holds' if ordering['on_roc'] else 'does not hold'} (FPR {_percent(on_roc['fpr'])} at TPR {_percent(on_roc['tpr'])}).",
        ]
    check = result.get("segmenter_check")
    if check is not None:
        lines.append(
            f"Segmenter IoU {_percent(check['iou'])} vs the best other method "
            f"({result['methods'][check['best_other']]['label']}) {_percent(check['best_other_iou'])}: "
            f"{'above' if check['holds'] else 'NOT above'}."
        )
    aucs = [f"index {result['roc']['index']['auc']:.4f}"]
    for key, name in (("deepfusenet", "DeepFuseNet"), ("segmenter", "segmenter")):
        if key in result["roc"]:
            aucs.append(f"{name} {result['roc'][key]['auc']:.4f}")
    lines += [f"ROC AUC: {', '.join(aucs)}.", ""]
    return "\n".join(lines)


def plot_roc(result: dict, path: Path, *, index_name: str = "MNDVI") -> None:
    """All three methods' ROC on one plot: index and DeepFuseNet curves, TRF's points."""
    from matplotlib.figure import Figure

    from preprocessing.figures import save_figure

    figure = Figure(figsize=(6, 5))
    axis = figure.subplots()
    roc = result["roc"]
    axis.plot(
        [1.0, *roc["index"]["fpr"], 0.0],  # the curve's ends: all pixels / no pixel detected
        [1.0, *roc["index"]["tpr"], 0.0],
        label=f"{index_name} over its threshold (AUC {roc['index']['auc']:.3f})",
    )
    for key, name in (("deepfusenet", "DeepFuseNet"), ("segmenter", "segmenter")):
        if key not in roc:
            continue
        axis.plot(
            [1.0, *roc[key]["fpr"], 0.0],  # the curve's ends: all pixels / no pixel detected
            [1.0, *roc[key]["tpr"], 0.0],
            label=f"{name} over its probability (AUC {roc[key]['auc']:.3f})",
        )
    for name, point in roc["trf_points"].items():
        axis.plot(point["fpr"], point["tpr"], "s", label=f"TRF {name}")
    markers = {"mndvi": "o", "index_fixed": "D", "ndvi_fitted": "v", "dvi_fitted": "^"}
    markers.update(deepfusenet="*", segmenter="P")
    for method, marker in markers.items():
        if method not in result["methods"]:
            continue
        pooled = result["methods"][method]["pooled"]
        axis.plot(
            pooled["fpr"],
            pooled["tpr"],
            marker,
            markersize=10,
            label=f"{result['methods'][method]['label']}",
        )
    axis.set_xlabel("FPR = FP / (FP + TN), pooled over pixels")
    axis.set_ylabel("TPR = TP / (TP + FN)")
    axis.set_xlim(0, 1)
    axis.set_ylim(0, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(loc="lower right", fontsize=7)
    figure.tight_layout()
    save_figure(figure, path, dpi=120)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.scenes.compare",
        description="Table 24: DeepFuseNet masks against MNDVI and TRF on the same pixels.",
    )
    parser.add_argument(
        "--run",
        "--compare",
        dest="run",
        type=Path,
        help="run folder (RUN/deepfusenet.keras and/or RUN/segmenter.keras + run.json), a .keras "
        "or an .onnx window classifier",
    )
    parser.add_argument(
        "--scenes", required=True, type=Path, help="scene-layout folder with visual/, ir/, masks/"
    )
    parser.add_argument("--out", type=Path, help="output folder (default: RUN/compare)")
    net = parser.add_argument_group("DeepFuseNet")
    add_windowing_options(net)
    net.add_argument(
        "--threshold", type=float, default=0.5, help="operating point: probability > threshold"
    )
    dense = parser.add_argument_group("dense segmenter")
    dense.add_argument(
        "--segmenter",
        type=Path,
        help="a segmenter run folder, .keras or exported .onnx (default: RUN/segmenter.keras "
        "when it exists)",
    )
    dense.add_argument(
        "--segment-threshold",
        type=float,
        help="operating point (default: run.json segment_threshold / the ONNX metadata)",
    )
    dense.add_argument(
        "--segment-val-scenes",
        type=Path,
        help="validation scenes to choose the threshold on when the run does not record one",
    )
    base = parser.add_argument_group("baselines")
    base.add_argument(
        "--index-threshold", type=float, help="also report index > T (e.g. 0.3 for NDVI)"
    )
    base.add_argument(
        "--index-name",
        default="MNDVI",
        help="name of the index in the table (NDVI for a near-IR band)",
    )
    base.add_argument(
        "--fit-thresholds-on",
        type=Path,
        help="training scenes (with masks): also report NDVI and DVI with the thresholds of "
        "highest pooled IoU there (preprocessing.threshold_fit)",
    )
    base.add_argument("--time-of-day", default="day", choices=["day", "night", "auto"])
    base.add_argument("--fusion", default="intersection", choices=["intersection", "union"])
    parser.add_argument("--overlays", type=int, default=3, help="scenes drawn side by side")
    parser.add_argument(
        "--registration",
        type=Path,
        help="reg.json of python -m preprocessing.register: warp IR frames onto visual ones",
    )
    return parser


def _models(
    args: argparse.Namespace, registration: Registration | None = None
) -> tuple[WindowClassifier | None, Segmenter | None]:
    """The window classifier and the segmenter the command line names (module docstring)."""
    if args.run is None and args.segmenter is None:
        raise ValueError("give --run/--compare RUN, --segmenter PATH or both")
    classifier, segmenter_path = None, args.segmenter
    run = args.run
    if run is not None and run.is_dir() and not (run / MODEL_FILE).is_file():
        if segmenter_path is None and (run / SEGMENTER_FILE).is_file():
            segmenter_path = run
        else:  # names what is missing
            classifier = load_classifier(run)
    elif run is not None:
        classifier = load_classifier(run)
        if segmenter_path is None and run.is_dir() and (run / SEGMENTER_FILE).is_file():
            segmenter_path = run
    segmenter = load_segmenter(segmenter_path) if segmenter_path is not None else None
    if segmenter is not None:
        if args.segment_threshold is not None:
            segmenter = dataclasses.replace(
                segmenter, threshold=args.segment_threshold, threshold_source="--segment-threshold"
            )
        elif segmenter.threshold is None and args.segment_val_scenes is not None:
            segmenter = choose_segmenter_threshold(segmenter, args.segment_val_scenes, registration)
    return classifier, segmenter


OPTIONS = (
    "--run/--compare, --scenes, --out, --window, --stride, --threshold, --batch-size, "
    "--label-region, --segmenter, --segment-threshold, --segment-val-scenes, --index-threshold, "
    "--index-name, --fit-thresholds-on, --time-of-day, --fusion, --overlays, --registration"
)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point (also ``python train.py --compare RUN``); returns the exit code.

    Arguments of train.py that are not the comparison's are refused with their names.
    """
    args, unknown = build_parser().parse_known_args(argv)
    if unknown:
        print(
            f"error: the comparison does not take {' '.join(unknown)}; its options: {OPTIONS}",
            file=sys.stderr,
        )
        return 2
    model = args.run if args.run is not None else args.segmenter
    out = args.out or (model if model is not None and model.is_dir() else Path(model).parent)
    out = args.out or out / "compare"
    try:
        registration = None
        if args.registration is not None:
            registration = read_registration(args.registration)
        classifier, segmenter = _models(args, registration)
        fitted = None
        if args.fit_thresholds_on is not None:
            fitted = threshold_fit.fit_index_thresholds(args.fit_thresholds_on)
        result = compare_scenes(
            classifier,
            args.scenes,
            out,
            window=args.window,
            stride=args.stride,
            threshold=args.threshold,
            batch_size=args.batch_size,
            label_region=args.label_region,
            index_threshold=args.index_threshold,
            index_name=args.index_name,
            time_of_day=args.time_of_day,
            fusion=args.fusion,
            n_overlays=args.overlays,
            segmenter=segmenter,
            fitted_thresholds=fitted,
            registration=registration,
        )
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(format_table(result))
    print(f"wrote {out}/table.md, table.json, roc.png, overlays/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
