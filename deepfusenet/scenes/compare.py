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
  ``probability > --threshold``; its ROC curve runs over the probability.

The IR frame is read once with :func:`preprocessing.image_io.read_thermal` (the kit's thermal
normalisation) and given to all methods. Written to ``--out`` (default ``RUN/compare``):
``table.md`` and ``table.json`` (pooled TPR, FPR, precision, IoU, F1, FP/TP per method, the
per-scene mean / std / min / max, seconds per frame, and whether the thesis's ordering holds),
``roc.png``, ``overlays/<scene>.png`` (green = TP, red = FP, blue = FN).

CLI::

    python -m deepfusenet.scenes.compare --run RUN --scenes DIR [--out DIR]
    python train.py --compare RUN --scenes DIR [--out DIR]      (delegates here)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from deepfusenet.runtime.windowed_inference import progress, resolve_label_region, resolve_windows
from deepfusenet.scenes.scene_masks import (
    WindowClassifier,
    add_windowing_options,
    load_classifier,
    vegetation_probability_map,
)
from deepfusenet.training.run_folder import json_safe
from preprocessing import indices, metrics, trf
from preprocessing.atomic_io import write_json_atomic, write_text_atomic
from preprocessing.scene_io import discover_scenes, load_scene, overlay, write_png

METRICS = metrics.METRIC_NAMES
OVERLAY_HEIGHT = 240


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


def compare_scenes(
    classifier: WindowClassifier,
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
) -> dict:
    """Run MNDVI, TRF and DeepFuseNet on the scenes and write the comparison (module docstring).

    Parameters
    ----------
    classifier : from :func:`deepfusenet.scenes.scene_masks.load_classifier`
    scenes_root : scene-layout folder with masks
    out : output folder
    window, stride, batch_size, label_region : DeepFuseNet windowing (see
        ``vegetation_probability_map``; the label region defaults to the model's own)
    threshold : DeepFuseNet operating point, ``probability > threshold``
    index_threshold : also report ``index > index_threshold`` (None: no such row)
    index_name : what to call the index (``NDVI`` when the IR band is near-infrared)
    time_of_day, fusion : TRF settings (``day|night|auto``; ``intersection|union``)
    n_overlays : scenes drawn side by side (the first ones by name)

    Returns
    -------
    the dict written to ``table.json``.

    Raises
    ------
    ValueError
        Bad scenes or settings (named).
    """
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"--threshold {threshold} must be a probability in [0, 1]")
    if fusion not in ("intersection", "union") or time_of_day not in ("day", "night", "auto"):
        raise ValueError(
            f"--fusion {fusion!r} must be intersection|union and --time-of-day {time_of_day!r} day|night|auto"
        )
    used_window, used_stride = resolve_windows(classifier.image_size, window, stride)
    scenes = discover_scenes(scenes_root, require_masks=True)
    out = Path(out)
    methods = (
        ["mndvi"]
        + (["index_fixed"] if index_threshold is not None else [])
        + ["trf", "deepfusenet"]
    )
    labels = {
        "mndvi": f"{index_name} (automatic threshold)",
        "index_fixed": f"{index_name} > {index_threshold} (fixed)",
        "trf": f"TRF ({fusion})",
        "deepfusenet": f"DeepFuseNet (p > {threshold})",
    }
    other_fusion = "union" if fusion == "intersection" else "intersection"
    preds = {m: [] for m in methods}
    seconds = {m: [] for m in methods}
    truths, index_scores, probabilities, trf_other = [], [], [], []
    for number, scene in enumerate(progress(scenes, len(scenes), "compare", enabled=show_progress)):
        loaded = load_scene(scene)
        visual, thermal, truth = loaded.visual, loaded.ir, loaded.mask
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
        mask, spent = _timed(trf.trf_mask, visual, thermal, fusion=fusion, time_of_day=time_of_day)
        preds["trf"].append(np.asarray(mask, dtype=bool))
        seconds["trf"].append(spent)
        trf_other.append(
            np.asarray(
                trf.trf_mask(visual, thermal, fusion=other_fusion, time_of_day=time_of_day),
                dtype=bool,
            )
        )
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
    roc_index = metrics.roc_curve(index_scores, truths, thresholds=np.linspace(-1.0, 1.0, 401))
    roc_deep = metrics.roc_curve(probabilities, truths, thresholds=np.linspace(0.0, 1.0, 201))
    trf_points = {
        fusion: table["trf"]["pooled"],
        other_fusion: metrics.pooled_metrics(trf_other, truths),
    }
    deep, trf_row, mndvi_row = (table[m]["pooled"] for m in ("deepfusenet", "trf", "mndvi"))
    baseline_fpr = min(trf_row["fpr"], mndvi_row["fpr"])
    on_roc = best_fpr_at_tpr(roc_deep, trf_row["tpr"])
    ordering = {
        "claim": "DeepFuseNet has a lower FPR than MNDVI and TRF at a TPR no lower than TRF's",
        "at_operating_point": bool(deep["tpr"] >= trf_row["tpr"] and deep["fpr"] < baseline_fpr),
        "deepfusenet_on_roc_at_trf_tpr": on_roc,
        "on_roc": bool(np.isfinite(on_roc["fpr"]) and on_roc["fpr"] < baseline_fpr),
        "note": "at_operating_point uses the fixed --threshold; on_roc picks the threshold on these same scenes (an oracle choice, not a fair operating point)",
    }
    result = {
        "scenes": str(Path(scenes_root).resolve()),
        "scene_names": [scene.name for scene in scenes],
        "model": classifier.source,
        "settings": {
            "window": used_window,
            "stride": used_stride,
            "threshold": threshold,
            "label_region": resolve_label_region(
                used_window, label_region, classifier.label_region
            ),
            "index_threshold": index_threshold,
            "fusion": fusion,
            "time_of_day": time_of_day,
            "image_size": classifier.image_size,
        },
        "methods": table,
        "roc": {
            "index": {k: roc_index[k] for k in ("thresholds", "tpr", "fpr", "auc")},
            "deepfusenet": {k: roc_deep[k] for k in ("thresholds", "tpr", "fpr", "auc")},
            "trf_points": {k: {"tpr": v["tpr"], "fpr": v["fpr"]} for k, v in trf_points.items()},
        },
        "ordering": ordering,
    }
    write_json_atomic(out / "table.json", json_safe(result, nan_as_text=True), indent=2)
    write_text_atomic(out / "table.md", format_table(result))
    plot_roc(result, out / "roc.png", index_name=index_name)
    return result


def _percent(value: float) -> str:
    return f"{100 * value:.2f}" if math.isfinite(value) else str(value)


def format_table(result: dict) -> str:
    """Markdown: pooled metrics per method (percent, FP/TP as a ratio), per-scene mean +- std, times."""
    lines = [
        f"Scenes: {len(result['scene_names'])} from `{result['scenes']}`; model `{result['model']}`.",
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
    ordering = result["ordering"]
    on_roc = ordering["deepfusenet_on_roc_at_trf_tpr"]
    lines += [
        "",
        f"Thesis ordering ({ordering['claim']}): at the operating point: "
        f"{'holds' if ordering['at_operating_point'] else 'does not hold'}; on the ROC curve "
        f"(threshold {on_roc['threshold']:.3f} chosen on these scenes): "
        f"{'holds' if ordering['on_roc'] else 'does not hold'} (FPR {_percent(on_roc['fpr'])} at TPR {_percent(on_roc['tpr'])}).",
        f"ROC AUC: index {result['roc']['index']['auc']:.4f}, DeepFuseNet {result['roc']['deepfusenet']['auc']:.4f}.",
        "",
    ]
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
    axis.plot(
        [1.0, *roc["deepfusenet"]["fpr"], 0.0],  # the curve's ends: all pixels / no pixel detected
        [1.0, *roc["deepfusenet"]["tpr"], 0.0],
        label=f"DeepFuseNet over its probability (AUC {roc['deepfusenet']['auc']:.3f})",
    )
    for name, point in roc["trf_points"].items():
        axis.plot(point["fpr"], point["tpr"], "s", label=f"TRF {name}")
    for method, marker in (("mndvi", "o"), ("index_fixed", "D"), ("deepfusenet", "*")):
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
        required=True,
        type=Path,
        help="run folder (RUN/deepfusenet.keras + run.json), a .keras or an .onnx model",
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
    base = parser.add_argument_group("baselines")
    base.add_argument(
        "--index-threshold", type=float, help="also report index > T (e.g. 0.3 for NDVI)"
    )
    base.add_argument(
        "--index-name",
        default="MNDVI",
        help="name of the index in the table (NDVI for a near-IR band)",
    )
    base.add_argument("--time-of-day", default="day", choices=["day", "night", "auto"])
    base.add_argument("--fusion", default="intersection", choices=["intersection", "union"])
    parser.add_argument("--overlays", type=int, default=3, help="scenes drawn side by side")
    return parser


def main(argv: list[str] | None = None) -> int:
    """CLI entry point (also ``python train.py --compare RUN``); returns the exit code.

    Arguments of train.py that are not the comparison's are refused with their names.
    """
    args, unknown = build_parser().parse_known_args(argv)
    if unknown:
        print(
            f"error: the comparison does not take {' '.join(unknown)}; its options: --run/--compare, --scenes, --out, --window, --stride, --threshold, --batch-size, --label-region, --index-threshold, --index-name, --time-of-day, --fusion, --overlays",
            file=sys.stderr,
        )
        return 2
    out = args.out or (args.run if args.run.is_dir() else args.run.parent) / "compare"
    try:
        classifier = load_classifier(args.run)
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
        )
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(format_table(result))
    print(f"wrote {out}/table.md, table.json, roc.png, overlays/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
