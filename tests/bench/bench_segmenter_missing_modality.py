"""CWFID, one camera down: the segmenter with a stream zeroed, with and without modality dropout.

    python tests/bench/bench_segmenter_missing_modality.py --work runs/bench_missing_modality
        [--scale 0.5 --weights ../shared/weights/vgg16_hed_bsds500_notop.weights.h5
         --precision bf16 --encoder-blocks 4 --freeze-blocks 2 --epochs 10 --steps-per-epoch 15
         --crop 192 --batch-size 8 --learning-rate 5e-4 --dropout 0.5]

(the defaults: four trainings, about 30 minutes on the shared 2-core CPU at scale 0.5).

Four segmenters trained by :func:`deepfusenet.training.segment_stage.train_segmenter` on CWFID
train 001-014 (threshold chosen on val 015-017), scored on test 018-020, same pixels, at
``--scale`` (frames shrunk first, area; masks nearest):

- ``fused``: both streams, no modality dropout;
- ``fused_dropout``: both streams, modality dropout ``--dropout`` (a sample loses one stream with
  that chance, each stream half the time);
- ``visual_only``: the thermal stream ALWAYS missing, in training, validation (best epoch,
  threshold) and test; the segmenter has no single-input build, so this is the same two-stream
  model fed :func:`deepfusenet.data.modality_dropout.missing_stream_frame` as its thermal input;
- ``thermal_only``: the same with the visual stream always missing.

Each model is scored with both streams, with the thermal stream zeroed and with the visual
stream zeroed (the missing stream fed ``missing_stream_frame``, :func:`segmenter_inputs`), at its
own run threshold (chosen on val in its training condition). Target (issue 11): with modality
dropout, IoU with either stream zeroed within 5 points of the single-stream model of the stream
that is left.

CWFID has no thermal camera: "visual" is the red + NIR composite (R = B = red, G = NIR) and
"thermal" is the NIR band alone, so the visual stream carries all the information; the
thermal-only model sees NIR without red. The index rows (NDVI fixed / Otsu / fitted, DVI fitted)
are those of ``bench_segmenter_cwfid.py`` at the same scale. Weights: the HED file (edge
detection on BSDS500), NOT ImageNet. Not collected by pytest (opt-in benchmark).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from bench_segmenter_cwfid import add_training_options, baselines, training_settings  # noqa: E402

import deepfusenet.models.segmenter  # noqa: E402, F401  (registers the custom layers)
from deepfusenet.data.modality_dropout import missing_stream_frame  # noqa: E402
from deepfusenet.data.scene_pipeline import SceneFrames, split_scene_frames  # noqa: E402
from deepfusenet.models.model_io import load_model  # noqa: E402
from deepfusenet.scenes.compare import STREAM_CONDITIONS, segmenter_inputs  # noqa: E402
from deepfusenet.scenes.cwfid_experiment import (  # noqa: E402
    CWFID,
    HED_WEIGHTS,
    SPLIT,
    WEIGHTS_NOTE,
    convert_cwfid,
)
from deepfusenet.training import segment_stage  # noqa: E402
from preprocessing import metrics  # noqa: E402
from preprocessing.atomic_io import write_json_atomic  # noqa: E402

#: model -> (modality dropout used, stream always missing in training / val / test)
MODELS = {
    "fused": (False, None),
    "fused_dropout": (True, None),
    "visual_only": (False, "thermal"),
    "thermal_only": (False, "visual"),
}
TARGET_POINTS = 5.0


def without_stream(frame: SceneFrames, stream: str) -> SceneFrames:
    """``frame`` with ``stream`` replaced by the missing-stream frame (float32)."""
    height, width = frame.mask.shape
    return dataclasses.replace(frame, **{stream: missing_stream_frame(height, width)})


@contextlib.contextmanager
def stream_always_missing(stream: str | None):
    """Make :func:`train_segmenter` see ``stream`` down everywhere (None: change nothing).

    Patches the stage's scene reader (val and test frames lose the stream, so the best epoch and
    the threshold are chosen in that condition) and its training dataset (the stream is replaced
    AFTER augmentation, as modality dropout does, so photometric jitter never touches it).
    """
    if stream is None:
        yield
        return
    import tensorflow as tf

    read, dataset = segment_stage.split_scene_frames, segment_stage.training_dataset
    missing = tf.constant(missing_stream_frame(1, 1)[0, 0])

    def split(*args, **kwargs):
        return {
            name: [without_stream(frame, stream) for frame in frames]
            for name, frames in read(*args, **kwargs).items()
        }

    def batches(*args, **kwargs):
        def drop(inputs, target):
            inputs = dict(inputs)
            inputs[stream] = tf.zeros_like(inputs[stream]) + missing
            return inputs, target

        return dataset(*args, **kwargs).map(drop)

    segment_stage.split_scene_frames, segment_stage.training_dataset = split, batches
    try:
        yield
    finally:
        segment_stage.split_scene_frames, segment_stage.training_dataset = read, dataset


def score_conditions(model_path: str, threshold: float, test: list[SceneFrames]) -> dict:
    """Pooled test metrics of a saved segmenter under every :data:`STREAM_CONDITIONS`."""
    model = load_model(model_path, compile=False)
    truths = [frame.mask != 0 for frame in test]
    rows = {}
    for condition, missing in STREAM_CONDITIONS.items():
        preds = []
        for frame in test:
            inputs = segmenter_inputs(frame.visual, frame.thermal, missing)
            probability = np.asarray(model.predict(inputs, verbose=0), np.float32)[0, ..., 0]
            preds.append(probability > threshold)
        rows[condition] = metrics.pooled_metrics(preds, truths)
    return rows


def verdict(results: dict) -> dict:
    """Issue 11's one-camera-down target from the scored models (those that have run)."""
    out = {}
    dropout = results.get("fused_dropout")
    for condition, single in (
        ("thermal_missing", "visual_only"),
        ("visual_missing", "thermal_only"),
    ):
        if dropout is None or single not in results:
            continue
        fused_iou = dropout["conditions"][condition]["iou"]
        single_iou = results[single]["conditions"][condition]["iou"]
        gap = 100.0 * (single_iou - fused_iou)
        out[condition] = {
            "fused_dropout_iou": fused_iou,
            f"{single}_iou": single_iou,
            "points_below_single_stream": gap,
            "met": bool(gap <= TARGET_POINTS),
        }
    return out


def print_table(results: dict, rows: dict) -> None:
    print(
        f"\n{'model':<16} {'threshold':>9} {'both':>8} {'thermal 0':>10} {'visual 0':>9}  (test IoU)"
    )
    for name, result in results.items():
        cells = [f"{result['conditions'][c]['iou']:.4f}" for c in STREAM_CONDITIONS]
        print(
            f"{name:<16} {result['threshold']:9.2f} {cells[0]:>8} {cells[1]:>10} {cells[2]:>9}"
            f"   ({result['train_seconds']:.0f} s training)"
        )
    for label, row in rows.items():
        print(f"{label:<72} IoU {row['iou']:.4f}")


def main(argv: list[str] | None = None) -> int:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("runs/bench_missing_modality"))
    parser.add_argument("--cwfid", type=Path, default=CWFID)
    parser.add_argument("--scale", type=float, default=0.5)
    add_training_options(parser, epochs=10, steps=15, crop=192)
    parser.add_argument("--dropout", type=float, default=0.5, help="modality dropout p")
    parser.add_argument("--models", default=",".join(MODELS), help="subset, comma-separated")
    args = parser.parse_args(argv)
    names = [name for name in args.models.split(",") if name]
    unknown = [name for name in names if name not in MODELS]
    if unknown:
        parser.error(f"unknown model(s) {unknown}; choose from {', '.join(MODELS)}")

    scenes = args.work / f"scenes_scale{args.scale:g}"
    if not (scenes / "masks").is_dir():
        convert_cwfid(args.cwfid, scenes, scale=args.scale)
    split = split_scene_frames(scenes, SPLIT)
    height, width = split["test"][0].mask.shape
    weights_note = WEIGHTS_NOTE if Path(args.weights) == HED_WEIGHTS else args.weights
    print(f"CWFID test 018-020 at {width}x{height} (scale {args.scale:g}); weights: {weights_note}")
    rows = baselines(split)
    report_path = args.work / "bench_missing_modality.json"
    results: dict = {}
    for name in names:
        dropout, missing = MODELS[name]
        config = segment_stage.SegmentConfig(
            scenes=scenes,
            out=args.work / name,
            split=SPLIT,
            modality_dropout=args.dropout if dropout else 0.0,
            **training_settings(args),
            overlays=0 if missing else 3,
        )
        print(f"\n== {name}: modality dropout {config.modality_dropout}, stream down: {missing}")
        started = time.perf_counter()
        with stream_always_missing(missing):
            trained = segment_stage.train_segmenter(config)
        seconds = time.perf_counter() - started
        threshold = trained["threshold"]["threshold"]
        results[name] = {
            "modality_dropout": config.modality_dropout,
            "stream_always_missing": missing,
            "threshold": threshold,
            "val_iou": trained["threshold"]["iou"],
            "train_seconds": trained["timings"]["train"],
            "stage_seconds": seconds,
            "conditions": score_conditions(trained["model"], threshold, split["test"]),
        }
        write_json_atomic(
            report_path,
            {
                "weights": weights_note,
                "scale": args.scale,
                "frame_size": [width, height],
                "args": vars(args) | {"work": str(args.work), "cwfid": str(args.cwfid)},
                "index_rows": rows,
                "models": results,
                "target": verdict(results),
            },
        )
        print_table(results, {})
    print_table(results, rows)
    for condition, check in verdict(results).items():
        print(
            f"{condition}: dropout model {check['fused_dropout_iou']:.4f}, "
            f"{check['points_below_single_stream']:+.1f} points below the single-stream model "
            f"(target <= {TARGET_POINTS:g}): {'met' if check['met'] else 'NOT met'}"
        )
    print(f"wrote {report_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
