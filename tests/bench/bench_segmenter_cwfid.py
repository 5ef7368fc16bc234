"""CWFID: the dense segmenter against NDVI (fixed 0.3, Otsu per frame) and DVI fitted on train.

    python tests/bench/bench_segmenter_cwfid.py --work runs/bench_segmenter_cwfid [--scale 1.0
        --weights ../shared/weights/vgg16_hed_bsds500_notop.weights.h5 --precision bf16
        --encoder-blocks 4 --freeze-blocks 2 --epochs 15 --steps-per-epoch 20 --crop 256
        --batch-size 8 --learning-rate 5e-4 ...]

(the defaults; about 12 minutes of wall time on the shared 2-core CPU at full resolution).
Set ``DEEPFUSENET_SHARED`` when ``../shared`` is not beside the repository.

CWFID images 001-020 (``../shared/data/cwfid``) in the scene layout of
:func:`deepfusenet.scenes.cwfid_experiment.convert_cwfid`: visual = the red + NIR composite as it
is (R = B = red, G = NIR), ir = its G channel, masks = CWFID's 0 (vegetation). With ``--scale``
< 1 every frame is shrunk first (area; masks nearest) and ALL methods are scored on the shrunk
pixels. Scenes: train 001-014, val 015-017, test 018-020.

Rows, all pooled over the full test frames 018-020, on the same pixels:

- the segmenter (:func:`deepfusenet.training.segment_stage.train_segmenter`), its threshold
  chosen on val (015-017);
- NDVI > 0.3 (fixed);
- NDVI > Otsu's threshold of each frame's NDVI (automatic);
- NDVI > t and DVI = (NIR - red) / 255 > t with t FITTED ON THE TRAINING SCENES 001-014
  (:func:`preprocessing.threshold_fit.fit_threshold`: the value of highest pooled IoU over a
  grid, every 0.005 for NDVI, every 1/255 step for DVI); DVI is the strongest simple baseline.

The weights are named in the output: the default file is VGG16 from HED edge detection on
BSDS500, NOT ImageNet. Not collected by pytest (opt-in benchmark).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from deepfusenet.data.scene_pipeline import SceneFrames, split_scene_frames  # noqa: E402
from deepfusenet.scenes.cwfid_experiment import (  # noqa: E402
    CWFID,
    HED_WEIGHTS,
    SPLIT,
    WEIGHTS_NOTE,
    convert_cwfid,
)
from deepfusenet.training.run_info import SEGMENTER_ARCHS  # noqa: E402
from deepfusenet.training.segment_stage import SegmentConfig, train_segmenter  # noqa: E402
from preprocessing import metrics  # noqa: E402
from preprocessing.atomic_io import write_json_atomic  # noqa: E402
from preprocessing.indices import dvi, ndvi  # noqa: E402
from preprocessing.thermal import threshold_otsu  # noqa: E402
from preprocessing.threshold_fit import FITTED_INDICES, fit_threshold  # noqa: E402

NDVI_FIXED = 0.3


def bands(frame: SceneFrames) -> tuple[np.ndarray, np.ndarray]:
    """(red, nir) (H, W) uint8 of a converted CWFID frame: visual R and the ir frame."""
    return frame.visual[..., 0], np.round(frame.thermal[..., 0]).astype(np.uint8)


def fit_index_threshold(name: str, frames: list[SceneFrames]) -> tuple[float, float]:
    """The ``name`` (ndvi|dvi) threshold of highest pooled IoU on ``frames``, and that IoU.

    :func:`preprocessing.threshold_fit.fit_threshold` over its grid (DVI: every 1/255 step).
    """
    function, grid = FITTED_INDICES[name]
    fit = fit_threshold(
        [function(*bands(frame)) for frame in frames], [frame.mask != 0 for frame in frames], grid
    )
    return fit.threshold, fit.iou


def score(preds: list[np.ndarray], frames: list[SceneFrames]) -> dict[str, float]:
    return metrics.pooled_metrics(preds, [frame.mask != 0 for frame in frames])


def baselines(split: dict[str, list[SceneFrames]]) -> dict[str, dict]:
    test = split["test"]
    index = [ndvi(*bands(frame)) for frame in test]
    rows = {
        f"NDVI > {NDVI_FIXED} (fixed)": score([v > NDVI_FIXED for v in index], test),
        "NDVI > Otsu per frame (auto)": score([v > threshold_otsu(v) for v in index], test),
    }
    for name, function in (("NDVI", ndvi), ("DVI", dvi)):
        threshold, train_iou = fit_index_threshold(name.lower(), split["train"])
        preds = [function(*bands(frame)) > threshold for frame in test]
        label = f"{name} > {threshold:.4f} (fitted on train 001-014, train IoU {train_iou:.4f})"
        rows[label] = score(preds, test)
    return rows


def add_training_options(
    parser: argparse.ArgumentParser, *, epochs: int, steps: int, crop: int
) -> None:
    """The segmenter-training options every segmenter bench takes (defaults differ per bench)."""
    parser.add_argument("--segmenter-arch", default="vgg16", choices=SEGMENTER_ARCHS)
    parser.add_argument("--weights", default=str(HED_WEIGHTS), help="vgg16 only")
    parser.add_argument("--precision", default="bf16", choices=("fp32", "bf16"))
    parser.add_argument("--encoder-blocks", type=int, default=4)
    parser.add_argument("--freeze-blocks", type=int, default=2)
    parser.add_argument("--epochs", type=int, default=epochs)
    parser.add_argument("--steps-per-epoch", type=int, default=steps)
    parser.add_argument("--crop", type=int, default=crop)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--learning-rate", type=float, default=5e-4)
    parser.add_argument("--seed", type=int, default=0)


def training_settings(args: argparse.Namespace) -> dict:
    """SegmentConfig keyword arguments from :func:`add_training_options`'s options."""
    names = ("weights", "encoder_blocks", "freeze_blocks", "crop", "batch_size", "epochs")
    names += ("steps_per_epoch", "learning_rate", "precision", "seed")
    return {"arch": args.segmenter_arch, **{name: getattr(args, name) for name in names}}


def main(argv: list[str] | None = None) -> int:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("runs/bench_segmenter_cwfid"))
    parser.add_argument("--cwfid", type=Path, default=CWFID)
    parser.add_argument("--scale", type=float, default=1.0)
    add_training_options(parser, epochs=15, steps=20, crop=256)
    parser.add_argument("--modality-dropout", type=float, default=0.0)
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)

    scenes = args.work / f"scenes_scale{args.scale:g}"
    if not (scenes / "masks").is_dir():
        convert_cwfid(args.cwfid, scenes, scale=args.scale)
    split = split_scene_frames(scenes, SPLIT)
    height, width = split["test"][0].mask.shape
    rows = baselines(split)
    weights_note = WEIGHTS_NOTE if Path(args.weights) == HED_WEIGHTS else args.weights
    if args.segmenter_arch == "compact":
        weights_note = "none (the compact segmenter trains from scratch)"
    print(
        f"CWFID, test 018-020 at {width}x{height} (scale {args.scale:g}); weights: {weights_note}"
    )

    config = SegmentConfig(
        scenes=scenes,
        out=args.work / "segmenter",
        split=SPLIT,
        modality_dropout=args.modality_dropout,
        resume=args.resume,
        **training_settings(args),
    )
    started = time.perf_counter()
    result = train_segmenter(config)
    wall = time.perf_counter() - started
    name = (
        f"segmenter ({args.segmenter_arch}"
        + (f", blocks {args.encoder_blocks}" if args.segmenter_arch == "vgg16" else "")
        + f", {args.precision}, threshold {result['threshold']['threshold']:.2f} from val)"
    )
    rows = {name: result["test"], **rows}
    print(
        f"\npooled over test 018-020 ({result['test']['tp'] + result['test']['fn']} vegetation px)"
    )
    print(f"{'method':<72} {'IoU':>7} {'TPR':>7} {'FPR':>7} {'prec':>7} {'F1':>7}")
    for method, row in rows.items():
        print(
            f"{method:<72} {row['iou']:7.4f} {row['tpr']:7.4f} {row['fpr']:7.4f} "
            f"{row['precision']:7.4f} {row['f1']:7.4f}"
        )
    best_baseline = max(row["iou"] for method, row in rows.items() if method != name)
    print(
        f"\nsegmenter IoU {result['test']['iou']:.4f} vs best baseline {best_baseline:.4f} "
        f"(target >= 0.93 and above every baseline: "
        f"{'met' if result['test']['iou'] >= 0.93 and result['test']['iou'] > best_baseline else 'NOT met'})"
    )
    print(
        f"stage wall time {wall:.0f} s (training {result['timings']['train']:.0f} s, "
        f"{result['timings']['test_per_frame']:.2f} s per full test frame)"
    )
    write_json_atomic(
        args.work / "bench_segmenter_cwfid.json",
        {
            "rows": rows,
            "weights": weights_note,
            "args": vars(args) | {"work": str(args.work), "cwfid": str(args.cwfid)},
            "result": result,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
