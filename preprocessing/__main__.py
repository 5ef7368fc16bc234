"""Command line: run the index/region baselines on a scene folder and measure them.

    python -m preprocessing --visual DIR --ir DIR [--masks DIR] --out DIR
        [--methods mndvi,thermal,trf,trf_union,trf_genetic,colour_thesis,mndvi_thesis,trf_thesis,
                   thermal_thesis]
        [--resize-ir]
        [--time-of-day day|night|auto] [--thermal-classes 2|3] [--max-histograms N]
        [--registration reg.json] [--fit-thresholds-on TRAIN_SCENES]

The ``*_thesis`` methods are vegdetect_IRR.m's composition (:mod:`preprocessing.trf_thesis`):
``colour_thesis`` the colour selection the listing scores as "MNDVI", ``mndvi_thesis`` colour
selection OR ``mndvi > 0.9``, ``trf_thesis`` that AND the gated genetic clustering's region;
``thermal_thesis`` is IR_Region.m's growth by intensity distance from a random seed in the band
(:func:`preprocessing.intensity_region.ir_region_thesis`, seeded, so repeatable).

``--registration`` (from ``python -m preprocessing.register``) warps every IR frame onto its
visual frame before the methods run (O-D rigs: both frames and the mask unwrapped first); it is
recorded in ``thresholds.json`` and ``metrics.json``.

Writes, under ``--out``:

- ``masks/<method>/<name>.png``: the method's mask (255 = vegetation, 0 = not);
- ``overlays/<method>/<name>.png``: the visual frame tinted green where the method sees
  vegetation (with masks: the frame dimmed, green = true positive, red = false positive, blue =
  missed vegetation; :func:`preprocessing.scene_io.overlay`);
- ``thresholds.json``: per image, the thresholds each method used, and the day/night polarity;
  with ``--fit-thresholds-on DIR`` also ``fitted_thresholds`` (the NDVI and DVI thresholds of
  highest pooled IoU on the scenes of DIR, :mod:`preprocessing.threshold_fit`, and DIR itself),
  applied as the methods ``ndvi_fitted`` and ``dvi_fitted`` (recorded in ``metrics.json`` too);
- with ``--masks``: ``metrics.json`` (per method: pooled ``tpr``, ``fpr``, ``precision``,
  ``iou``, ``f1``, ``fp_tp`` and counts, and the same per image; undefined ratios are null; and
  ``thesis``: the dissertation's Table 21 measures, :func:`preprocessing.metrics.thesis_measures`,
  whose "False % Positive" is FP / (TP + FN), not the kit's FPR) and
  ``plots/roc.png`` (ROC over each method's threshold, pooled pixels);
- ``plots/histograms/<name>.png`` for the first ``--max-histograms`` images: RGB, IR and MNDVI
  histograms with the thresholds drawn (dissertation Fig. 42-44).

Frames a method cannot process (``--time-of-day auto`` that cannot tell day from night on a
frame, say) are skipped with an error line naming the frame and why; the other frames are
finished, and ``thresholds.json`` / ``metrics.json`` list the skipped ones under
``failed_frames``. Frames that are valid files but wrong for a method get a warning line naming
them, recorded under ``warnings`` per image in ``thresholds.json``: a grey visual frame
(R = G = B), with which MNDVI compares the IR band with a grey level instead of red.

Exit status 0 on success, 1 when some frames failed (the others are written), 2 on a usage or
input error (the message names the files; nothing this run wrote is left under ``--out``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from preprocessing.atomic_io import write_json_atomic
from preprocessing.input_checks import grey_visual_warning
from preprocessing.intensity_region import ir_region_thesis
from preprocessing.metrics import (
    per_image_metrics,
    pooled_metrics,
    roc_counts,
    roc_from_counts,
    thesis_measures,
)
from preprocessing.plots import plot_histograms, plot_roc
from preprocessing.registration_file import load_registered_scene, read_registration
from preprocessing.scene_io import LoadedScene, load_scene, overlay, pair_scene_folders, write_png
from preprocessing.staged_outputs import staged_outputs
from preprocessing.thermal import thermal_region
from preprocessing.threshold_fit import DVI_GRID, NDVI_GRID, fit_index_thresholds, index_score
from preprocessing.trf import TrfResult, fuse_masks, trf_details
from preprocessing.trf_thesis import ThesisTrfResult, trf_thesis_details

INDEX_THRESHOLDS = np.linspace(-1.0, 1.0, 201)
THERMAL_THRESHOLDS = np.arange(257, dtype=np.float64) - 0.5


@dataclass(frozen=True)
class MethodOutput:
    """A method's result on one frame: mask, per-pixel score for the ROC, thresholds used."""

    mask: np.ndarray
    score: np.ndarray
    thresholds: dict[str, float]


def _trf_output(details: TrfResult) -> MethodOutput:
    return MethodOutput(
        mask=details.mask,
        # Sweeping the MNDVI threshold inside the thermal region.
        score=np.where(details.thermal_region, details.index, -np.inf),
        thresholds={
            "mndvi": details.index_threshold,
            "T1": details.band[0],
            "T2": details.band[1],
        },
    )


def _mndvi(details: TrfResult, _: LoadedScene, __: dict) -> MethodOutput:
    return MethodOutput(details.mndvi_mask, details.index, {"mndvi": details.index_threshold})


def _thermal(details: TrfResult, scene: LoadedScene, options: dict) -> MethodOutput:
    polarity = details.time_of_day
    mask = thermal_region(scene.ir, polarity, n_classes=options["thermal_classes"])
    # ROC over the band's moving edge: T2 by day (pixels colder than T1, the sky, never count),
    # T1 by night (pixels warmer than T2, the warm bodies, never count).
    if polarity == "day":
        above_sky = scene.ir > details.band[0] if details.band[0] > scene.ir.min() else True
        score = np.where(above_sky, 255.0 - scene.ir, -np.inf)
    else:
        score = np.where(scene.ir <= details.band[1], scene.ir, -np.inf)
    return MethodOutput(mask, score, {"T1": details.band[0], "T2": details.band[1]})


def _trf(details: TrfResult, _: LoadedScene, __: dict) -> MethodOutput:
    return _trf_output(details)


def _trf_union(details: TrfResult, _: LoadedScene, __: dict) -> MethodOutput:
    # Same MNDVI mask and thermal region as the intersection: only the fusion step differs.
    union = fuse_masks(details.mndvi_mask, details.thermal_region, "union")
    score = np.where(details.thermal_region, 1.0, details.index)
    return MethodOutput(union, score, _trf_output(details).thresholds)


def _trf_genetic(details: TrfResult, scene: LoadedScene, options: dict) -> MethodOutput:
    genetic = trf_details(scene.visual, scene.ir, thermal_split="genetic", **options)
    return _trf_output(genetic)


_THESIS_LAST: dict = {}


def _thesis_details(details: TrfResult, scene: LoadedScene) -> ThesisTrfResult:
    # The three *_thesis methods share one genetic clustering per frame, with the kit's polarity.
    if _THESIS_LAST.get("scene") is not scene:
        _THESIS_LAST.clear()
        _THESIS_LAST["scene"] = scene
        _THESIS_LAST["result"] = trf_thesis_details(
            scene.visual, scene.ir, time_of_day=details.time_of_day
        )
    return _THESIS_LAST["result"]


def _thesis_thresholds(thesis: ThesisTrfResult) -> dict[str, float]:
    return {
        "mndvi_fixed": thesis.index_threshold,
        "T1": thesis.band[0],
        "T2": thesis.band[1],
        "ga_cost": thesis.clusters.cost,
        "ga_vegetation_centre": float(thesis.clusters.centres[thesis.vegetation_cluster].mean()),
    }


def _colour_thesis(details: TrfResult, scene: LoadedScene, _: dict) -> MethodOutput:
    thesis = _thesis_details(details, scene)
    return MethodOutput(thesis.colour, thesis.colour.astype(np.float64), {})


def _mndvi_thesis(details: TrfResult, scene: LoadedScene, _: dict) -> MethodOutput:
    thesis = _thesis_details(details, scene)
    # Sweeping irCompare's T; the colour selection is in at every threshold.
    score = np.where(thesis.colour, np.inf, details.index)
    return MethodOutput(thesis.mndvi_mask, score, {"mndvi_fixed": thesis.index_threshold})


def _trf_thesis(details: TrfResult, scene: LoadedScene, _: dict) -> MethodOutput:
    thesis = _thesis_details(details, scene)
    score = np.where(thesis.thermal_region, np.where(thesis.colour, np.inf, details.index), -np.inf)
    return MethodOutput(thesis.mask, score, _thesis_thresholds(thesis))


def _thermal_thesis(details: TrfResult, scene: LoadedScene, _: dict) -> MethodOutput:
    thesis = _thesis_details(details, scene)
    try:
        region = ir_region_thesis(scene.ir, thesis.band)
    except ValueError as error:  # the listing's seed loop would never end on such a frame
        raise ValueError(f"thermal_thesis on scene {scene.name!r}: {error}") from error
    thresholds = {"T1": thesis.band[0], "T2": thesis.band[1]}
    return MethodOutput(region, region.astype(np.float64), thresholds)


def _fitted(index: str, threshold: float) -> Callable[[TrfResult, LoadedScene, dict], MethodOutput]:
    def method(_: TrfResult, scene: LoadedScene, __: dict) -> MethodOutput:
        score = index_score(index, scene.visual, scene.ir)
        return MethodOutput(score > threshold, score, {index: threshold})

    return method


def _needs_fit(_: TrfResult, __: LoadedScene, ___: dict) -> MethodOutput:
    raise ValueError("the fitted methods need --fit-thresholds-on TRAIN_SCENES")


METHODS: dict[str, tuple[Callable[[TrfResult, LoadedScene, dict], MethodOutput], np.ndarray]] = {
    "mndvi": (_mndvi, INDEX_THRESHOLDS),
    "thermal": (_thermal, THERMAL_THRESHOLDS),
    "trf": (_trf, INDEX_THRESHOLDS),
    "trf_union": (_trf_union, INDEX_THRESHOLDS),
    "trf_genetic": (_trf_genetic, INDEX_THRESHOLDS),
    "colour_thesis": (_colour_thesis, INDEX_THRESHOLDS),
    "mndvi_thesis": (_mndvi_thesis, INDEX_THRESHOLDS),
    "trf_thesis": (_trf_thesis, INDEX_THRESHOLDS),
    "thermal_thesis": (_thermal_thesis, INDEX_THRESHOLDS),
    "ndvi_fitted": (_needs_fit, NDVI_GRID),  # bound to the fitted threshold in run()
    "dvi_fitted": (_needs_fit, DVI_GRID),
}
FITTED_METHODS = ("ndvi_fitted", "dvi_fitted")


def parse_methods(text: str) -> list[str]:
    """Split ``--methods`` and check every name; raise ValueError naming the unknown ones."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in METHODS]
    if unknown or not names:
        raise ValueError(
            f"unknown method(s) {unknown or text!r}; choose from {', '.join(METHODS)} "
            "(comma-separated)"
        )
    return list(dict.fromkeys(names))


def _json_safe(value):
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(item) for item in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically; NaN/inf (undefined ratios) become null."""
    write_json_atomic(path, _json_safe(data), indent=2, allow_nan=False)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m preprocessing",
        description="MNDVI, thermal-region and TRF vegetation masks of a scene folder, with "
        "pixel metrics against ground-truth masks.",
    )
    inputs = parser.add_argument_group("inputs")
    inputs.add_argument("--visual", type=Path, required=True, help="folder of visual frames")
    inputs.add_argument("--ir", type=Path, required=True, help="folder of IR frames (same stems)")
    inputs.add_argument("--masks", type=Path, help="folder of ground-truth masks (non-zero = veg)")
    inputs.add_argument(
        "--resize-ir", action="store_true", help="resize IR frames to the visual size"
    )
    inputs.add_argument(
        "--registration",
        type=Path,
        help="reg.json (python -m preprocessing.register): warp IR onto visual frames first",
    )
    method = parser.add_argument_group("methods")
    method.add_argument(
        "--methods", default="mndvi,thermal,trf,trf_union", help=f"from: {', '.join(METHODS)}"
    )
    method.add_argument(
        "--time-of-day",
        choices=("day", "night", "auto"),
        default="auto",
        help="thermal polarity: vegetation cooler (day) or warmer (night); auto infers it per "
        "frame: day when the green-looking (excess-green) pixels are cooler than the rest, sky "
        "left out",
    )
    method.add_argument(
        "--thermal-classes",
        type=int,
        choices=(2, 3),
        default=3,
        help="3 (default): sky / vegetation / warm ground by day (frames that see the sky); "
        "2: cool / warm (frames of the ground alone)",
    )
    method.add_argument(
        "--fit-thresholds-on",
        type=Path,
        metavar="TRAIN_SCENES",
        help="scene folder with masks (visual/, ir/, masks/): adds ndvi_fitted and dvi_fitted, "
        "NDVI and DVI thresholded where their pooled IoU on those scenes is highest",
    )
    output = parser.add_argument_group("outputs")
    output.add_argument("--out", type=Path, required=True, help="output folder")
    output.add_argument(
        "--max-histograms", type=int, default=8, help="histogram plots for the first N images"
    )
    output.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def run(args: argparse.Namespace) -> dict:
    """Process the scene folders as the parsed arguments say; return the metrics dict (or {}).

    The outputs are written into a staging folder and merged into ``args.out`` only when the run
    ends without error (:func:`preprocessing.staged_outputs.staged_outputs`): a refused input or an
    interrupt leaves ``args.out`` as it was. Frames skipped for a method's error do not count as
    an error here: the others' outputs are merged in and ``failed_frames`` lists the skipped ones.
    """
    methods = parse_methods(args.methods)
    functions = {name: METHODS[name][0] for name in methods}
    fitted = None
    if args.fit_thresholds_on is not None:
        fitted = fit_index_thresholds(args.fit_thresholds_on)
        methods += [name for name in FITTED_METHODS if name not in methods]
        for index, fit in fitted["indices"].items():
            functions[f"{index}_fitted"] = _fitted(index, fit["threshold"])
    elif set(methods) & set(FITTED_METHODS):
        raise ValueError(
            f"--methods {args.methods!r} names fitted methods; add --fit-thresholds-on TRAIN_SCENES"
        )
    scenes = pair_scene_folders(args.visual, args.ir, args.masks)
    registration = None
    if args.registration is not None:
        if args.resize_ir:
            raise ValueError(
                "--registration already maps IR frames onto visual ones; drop --resize-ir"
            )
        registration = read_registration(args.registration)
    with staged_outputs(args.out) as staging:
        return _write_outputs(args, staging, scenes, methods, functions, registration, fitted)


def _write_outputs(args, out, scenes, methods, functions, registration, fitted) -> dict:
    """The masks, overlays, JSON records and plots of every scene, written under ``out``."""
    options = {"time_of_day": args.time_of_day, "thermal_classes": args.thermal_classes}
    started = time.perf_counter()
    masks: dict[str, list[np.ndarray]] = {name: [] for name in methods}
    truths: list[np.ndarray] = []
    roc_totals = {name: None for name in methods}
    thresholds_record: dict[str, dict] = {}
    failed: dict[str, str] = {}
    done: list[str] = []
    for number, scene_files in enumerate(scenes, start=1):
        if registration is None:
            scene = load_scene(scene_files, resize_ir=args.resize_ir)
        else:
            scene = load_registered_scene(scene_files, registration)
        warnings = [] if "mndvi" not in methods else [grey_visual_warning(scene.visual)]
        warnings = [f"visual frame {scene_files.visual}: {text}" for text in warnings if text]
        for text in warnings:
            print(f"warning: {text}", file=sys.stderr)
        try:
            details = trf_details(scene.visual, scene.ir, **options)
            results = {name: functions[name](details, scene, options) for name in methods}
        except ValueError as error:  # this frame only: the others are finished
            failed[scene.name] = f"{scene_files.visual}: {error}"
            print(f"error: frame {scene.name!r} skipped: {failed[scene.name]}", file=sys.stderr)
            continue
        done.append(scene.name)
        record = {"time_of_day": details.time_of_day}
        if warnings:
            record["warnings"] = warnings
        for name in methods:
            result, roc_thresholds = results[name], METHODS[name][1]
            write_png(
                out / "masks" / name / f"{scene.name}.png", result.mask.astype(np.uint8) * 255
            )
            write_png(
                out / "overlays" / name / f"{scene.name}.png",
                overlay(scene.visual, result.mask, scene.mask),
            )
            record[name] = result.thresholds
            if scene.mask is not None:
                masks[name].append(result.mask)
                counts = roc_counts(result.score, scene.mask, roc_thresholds)
                total = roc_totals[name]
                if total is None:
                    roc_totals[name] = counts
                else:
                    for key in counts:
                        total[key] = total[key] + counts[key]
        thresholds_record[scene.name] = record
        if scene.mask is not None:
            truths.append(scene.mask)
        if number <= args.max_histograms:
            plot_histograms(
                scene.visual,
                scene.ir,
                out / "plots" / "histograms" / f"{scene.name}.png",
                ir_thresholds={"T1": details.band[0], "T2": details.band[1]},
                index=details.index,
                index_thresholds={"MNDVI": details.index_threshold},
                title=f"{scene.name} ({details.time_of_day})",
            )
        if not args.quiet:
            elapsed = time.perf_counter() - started
            print(f"[{number}/{len(scenes)}] {scene.name} ({elapsed:.1f} s)", file=sys.stderr)
    seconds = time.perf_counter() - started
    applied = {} if registration is None else {"registration": registration.summary()}
    summary = {"seconds": seconds, "n_images": len(done), **applied, "images": thresholds_record}
    if failed:
        summary["failed_frames"] = failed
    if fitted:
        summary["fitted_thresholds"] = fitted
    write_json(out / "thresholds.json", summary)
    if not truths:
        return {"failed_frames": failed} if failed else {}
    names = done
    metrics: dict = {"n_images": len(done), "seconds": seconds, **applied, "methods": {}}
    if failed:
        metrics["failed_frames"] = failed
    if fitted:
        metrics["fitted_thresholds"] = fitted
    curves, points = {}, {}
    for name in methods:
        pooled = pooled_metrics(masks[name], truths)
        images = per_image_metrics(masks[name], truths)
        per_image = dict(zip(names, images, strict=True))
        metrics["methods"][name] = {
            "pooled": pooled,
            "per_image": per_image,
            "thesis": thesis_measures(images),
        }
        totals = roc_totals[name]
        curves[name] = roc_from_counts(
            METHODS[name][1], totals["tp"], totals["fp"], totals["positives"], totals["negatives"]
        )
        metrics["methods"][name]["roc_auc"] = curves[name]["auc"]
        points[name] = (pooled["fpr"], pooled["tpr"])
    write_json(out / "metrics.json", metrics)
    plot_roc(curves, out / "plots" / "roc.png", operating_points=points)
    return metrics


def _percent(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.max_histograms < 0:
            raise ValueError(f"--max-histograms must be >= 0, got {args.max_histograms}")
        metrics = run(args)
    except (ValueError, OSError) as error:  # SceneError is a ValueError; messages name the files
        print(f"error: {error}", file=sys.stderr)
        return 2
    if metrics.get("methods"):
        for name, result in metrics["methods"].items():
            pooled = result["pooled"]
            print(
                f"{name:12s} TPR {pooled['tpr']:.4f}  FPR {pooled['fpr']:.4f}  "
                f"precision {pooled['precision']:.4f}  IoU {pooled['iou']:.4f}  "
                f"F1 {pooled['f1']:.4f}  FP/TP {pooled['fp_tp']:.4f}"
            )
        print("thesis Table 21 measures (per-image means; False % = FP / (TP + FN), not FPR):")
        for name, result in metrics["methods"].items():
            thesis = result["thesis"]
            print(
                f"{name:14s} True % {_percent(thesis['thesis_tp_percent'])}  "
                f"False % {_percent(thesis['thesis_fp_percent'])}  "
                f"FP/TP {_percent(thesis['thesis_fp_tp'], 4)}  "
                f"peak FP/TP {_percent(thesis['thesis_peak_fp_tp'], 4)}"
            )
    print(f"wrote {args.out}", file=sys.stderr)
    failed = metrics.get("failed_frames", {})
    if failed:
        print(
            f"error: {len(failed)} frame(s) failed and were skipped: {', '.join(failed)} "
            f"(reasons above and in {args.out / 'thresholds.json'})",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
