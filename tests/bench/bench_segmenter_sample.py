"""The sample's scenes, day and night: the dense segmenter against the window classifier.

    python tests/bench/bench_segmenter_sample.py --work runs/sample_seg
        [--window-run runs/sample_seg/window_run --window-stride 8 --epochs 8
         --steps-per-epoch 15 --crop 192 ...]

Scenes: ``python -m plants18 --out WORK/data --patch-size 32 --train 1 --val 1 --test 1
--scenes 24 --donuts 0 --time-of-day both`` (made when absent): 24 layouts of 240 x 640, each by
day and by night (48 scenes). Layouts 8-19 train, 20-23 validate (the segmenter's best epoch and
threshold), 0-7 are scored (16 scenes: the default sample's 8 layouts, day and night), by scene,
never by pixel; the window classifier's patches come from the same split
(``deepfusenet.scenes.scene_patches --split`` with :func:`split_spec`).

The segmenter (:func:`deepfusenet.training.segment_stage.train_segmenter`, HED weights: edge
detection, NOT ImageNet) and, with ``--window-run``, the window classifier of that run folder
are scored by :func:`deepfusenet.scenes.compare.compare_scenes` on the same pixels of the 16
test scenes, beside MNDVI (automatic), MNDVI/DVI fitted on the 24 training scenes and TRF
(``--time-of-day auto``: the scenes are day and night). Day and night are also pooled apart.
Writes ``WORK/compare/`` (table.md, table.json, overlays) and ``WORK/bench_segmenter_sample.json``.
Not collected by pytest (opt-in benchmark).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from bench_segmenter_cwfid import add_training_options, training_settings  # noqa: E402

from deepfusenet.scenes.compare import compare_scenes, format_table, load_segmenter  # noqa: E402
from deepfusenet.scenes.cwfid_experiment import HED_WEIGHTS, WEIGHTS_NOTE  # noqa: E402
from deepfusenet.scenes.scene_masks import load_classifier  # noqa: E402
from deepfusenet.training.segment_stage import SegmentConfig, train_segmenter  # noqa: E402
from preprocessing import metrics  # noqa: E402
from preprocessing.atomic_io import write_json_atomic  # noqa: E402
from preprocessing.scene_io import discover_scenes  # noqa: E402
from preprocessing.threshold_fit import fit_index_thresholds  # noqa: E402

LAYOUTS = {"train": range(8, 20), "val": range(20, 24), "test": range(0, 8)}
TIMES = ("day", "night")


def split_spec() -> str:
    """``train:scene_008_day,scene_008_night,...,val:...,test:...`` (day and night share numbers)."""
    return ",".join(
        f"{split}:" + ",".join(f"scene_{n:03d}_{t}" for n in numbers for t in TIMES)
        for split, numbers in LAYOUTS.items()
    )


def linked_subset(scenes: Path, out: Path, numbers: range) -> Path:
    """A scene folder of hard links to the layouts ``numbers`` (day and night) of ``scenes``."""
    wanted = {f"scene_{n:03d}_{t}" for n in numbers for t in TIMES}
    for scene in discover_scenes(scenes):
        if scene.name not in wanted:
            continue
        for role, path in (("visual", scene.visual), ("ir", scene.ir), ("masks", scene.mask)):
            target = out / role / path.name
            target.parent.mkdir(parents=True, exist_ok=True)
            if not target.exists():
                os.link(path, target)
    return out


def pooled_by_time(row: dict) -> dict[str, float]:
    """Pooled IoU of a method over the day scenes and over the night scenes."""
    out = {}
    for time_of_day in TIMES:
        scenes = [v for name, v in row["per_scene"].items() if name.endswith(time_of_day)]
        counts = {key: sum(v[key] for v in scenes) for key in ("tp", "fp", "tn", "fn")}
        out[time_of_day] = metrics.metrics_from_counts(counts)["iou"]
    return out


def main(argv: list[str] | None = None) -> int:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("runs/sample_seg"))
    parser.add_argument("--window-run", type=Path, help="window-classifier run folder")
    parser.add_argument("--window-stride", type=int, default=8)
    add_training_options(parser, epochs=8, steps=15, crop=192)
    args = parser.parse_args(argv)

    data = args.work / "data"
    if not (data / "scenes" / "masks").is_dir():
        subprocess.run(
            [sys.executable, "-m", "plants18", "--out", str(data), "--patch-size", "32",
             "--train", "1", "--val", "1", "--test", "1", "--scenes", "24", "--donuts", "0",
             "--time-of-day", "both"],
            check=True,
        )  # fmt: skip
    scenes = data / "scenes"
    test_scenes = linked_subset(scenes, args.work / "test_scenes", LAYOUTS["test"])
    train_scenes = linked_subset(scenes, args.work / "train_scenes", LAYOUTS["train"])

    started = time.perf_counter()
    trained = train_segmenter(
        SegmentConfig(
            scenes=scenes,
            out=args.work / "segmenter",
            split=split_spec(),
            **training_settings(args),
        )
    )
    stage_seconds = time.perf_counter() - started
    segmenter = dataclasses.replace(
        load_segmenter(trained["model"]),
        threshold=trained["threshold"]["threshold"],
        threshold_source=f"chosen on val layouts 20-23 (IoU {trained['threshold']['iou']:.4f})",
    )
    classifier = load_classifier(args.window_run) if args.window_run else None
    result = compare_scenes(
        classifier,
        test_scenes,
        args.work / "compare",
        window=32 if classifier else None,
        stride=args.window_stride if classifier else None,
        batch_size=64,
        time_of_day="auto",
        n_overlays=4,
        segmenter=segmenter,
        fitted_thresholds=fit_index_thresholds(train_scenes),
    )
    print(format_table(result))
    by_time = {name: pooled_by_time(row) for name, row in result["methods"].items()}
    print(f"{'method':<60} {'IoU day':>8} {'IoU night':>10}")
    for name, row in result["methods"].items():
        print(f"{row['label']:<60} {by_time[name]['day']:8.4f} {by_time[name]['night']:10.4f}")
    if classifier is not None:
        ok = all(by_time["segmenter"][t] > by_time["deepfusenet"][t] for t in TIMES)
        print(
            f"segmenter IoU above the window classifier's, day and night: {'met' if ok else 'NOT met'}"
        )
    print(f"segment stage {stage_seconds:.0f} s (training {trained['timings']['train']:.0f} s)")
    write_json_atomic(
        args.work / "bench_segmenter_sample.json",
        {
            "weights": WEIGHTS_NOTE if Path(args.weights) == HED_WEIGHTS else args.weights,
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "split": split_spec(),
            "stage_seconds": stage_seconds,
            "segment": {k: trained[k] for k in ("threshold", "test", "timings")},
            "iou_by_time": by_time,
            "pooled": {name: row["pooled"] for name, row in result["methods"].items()},
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
