"""The Table 24 experiment on real data: CWFID (red + near-infrared), DeepFuseNet against NDVI/MNDVI.

Steps (each written under ``--work``):

1. ``scenes/``: CWFID images 001-020 in the scene layout, as ``../shared/data/cwfid/README.md``
   describes: ``visual`` = the composite as it is (R = B = red, G = NIR), ``ir`` = its G channel
   (the NIR band, 8-bit grey), ``masks`` = 255 where the CWFID mask is 0 (vegetation). With
   ``--scale`` < 1 every frame is shrunk (area interpolation; masks nearest-neighbour) so that the
   CPU can afford dense windows; all methods are then measured on the same shrunk pixels.
   ``scenes_val/`` (015-017) and ``scenes_test/`` (018-020) hold hard links to those scenes.
2. ``patches/``: :func:`deepfusenet.scenes.scene_patches.build_patches` with splits train 001-014,
   val 015-017, test 018-020 (by scene, never by patch).
3. ``run/``: :func:`deepfusenet.training.trainer.run_training`, in this process, with the
   settings of ``python train.py --data patches --out run --weights W --image-size S
   --batch-size 32 --stages bottleneck finetune fuse --bottleneck-epochs 8 --finetune-epochs 2
   --fuse-epochs 4 --augmented-copies 1`` (the stages, epochs and copies are options here). W
   defaults to
   ``../shared/weights/vgg16_hed_bsds500_notop.weights.h5``: VGG16 trained for *edge detection*
   (HED on BSDS500), **not ImageNet**; every report says so.
4. The DeepFuseNet operating point is chosen on the validation scenes (the threshold of highest
   pooled IoU), never on the test scenes.
5. ``compare/``: :func:`deepfusenet.scenes.compare.compare_scenes` on the test scenes, with the index
   named NDVI (with a near-IR band the thesis's MNDVI is the classical NDVI) and a fixed
   ``NDVI > 0.3`` row, the bar to clear, and NDVI and DVI with the thresholds fitted on the
   training scenes 001-014 (``scenes_train/``, :func:`preprocessing.threshold_fit.fit_index_thresholds`),
   the strongest simple baselines. TRF runs too, but CWFID has no thermal band: its
   "thermal region" is grown on the NIR frame, so that row is not the thesis's TRF. With
   ``--segmenter PATH`` the dense segmenter is scored in the same table (its threshold from its
   run, else chosen on ``scenes_val/``).

``experiment.json`` records the settings, the training configuration, the chosen threshold and
the wall times.

CLI::

    python -m deepfusenet.scenes.cwfid_experiment --work runs/cwfid [--scale 0.5 --window 24 --stride 12
        --image-size 32 --max-per-class 800 --stages ... --bottleneck-epochs 8 ...]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from deepfusenet.scenes.scene_patches import build_patches, parse_split_spec
from preprocessing.atomic_io import write_json_atomic
from preprocessing.scene_io import discover_scenes, read_mask, write_scene

if TYPE_CHECKING:
    from deepfusenet.training.trainer import TrainConfig

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("DEEPFUSENET_SHARED", REPO.parent / "shared"))
CWFID = SHARED / "data" / "cwfid"
HED_WEIGHTS = SHARED / "weights" / "vgg16_hed_bsds500_notop.weights.h5"
SPLIT = "train:1-14,val:15-17,test:18-20"
TRAIN_STAGES = ("bottleneck", "finetune", "fuse")
TRAIN_EPOCHS = {"bottleneck": 8, "finetune": 2, "fuse": 4}
TRAIN_BATCH_SIZE = 32
WEIGHTS_NOTE = "VGG16 conv weights from HED edge detection on BSDS500 (not ImageNet)"


def convert_cwfid(
    source: Path, scenes: Path, *, scale: float = 1.0, numbers=range(1, 21)
) -> list[str]:
    """Write CWFID images in the scene layout (module docstring, step 1).

    Returns
    -------
    the scene names written (``001`` ...).

    Raises
    ------
    ValueError
        A missing image or mask, or a scale outside (0, 1].
    """
    names = []
    for number in numbers:
        name = f"{number:03d}"
        visual, nir, vegetation = read_cwfid_image(source, name, scale=scale)
        write_scene(scenes, name, visual, nir, vegetation)
        names.append(name)
    return names


def scaled_size(shape: tuple[int, ...], scale: float) -> tuple[int, int]:
    """``(width, height)`` of a frame of ``shape`` (H, W, ...) shrunk by ``scale`` (cv2 order)."""
    return int(round(shape[1] * scale)), int(round(shape[0] * scale))


def read_cwfid_image(
    source: Path, name: str, *, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One CWFID image as the scene layout holds it (module docstring, step 1).

    Parameters
    ----------
    source : the CWFID folder (``images/NNN_image.png``, ``masks/NNN_mask.png``)
    name : the image number as written in the file names, e.g. ``"001"``
    scale : shrink factor in (0, 1]; frames by area interpolation, the mask nearest-neighbour

    Returns
    -------
    visual : (H, W, 3) uint8 RGB, the composite as it is (R = B = red, G = NIR)
    nir : (H, W) uint8, its G channel (the near-infrared band)
    vegetation : (H, W) uint8, 255 where the CWFID mask is 0 (vegetation), else 0

    Raises
    ------
    ValueError
        A missing or unreadable image or mask, or a scale outside (0, 1].
    """
    if not 0 < scale <= 1:
        raise ValueError(f"--scale {scale} must lie in (0, 1]")
    image_path, mask_path = (
        source / "images" / f"{name}_image.png",
        source / "masks" / f"{name}_mask.png",
    )
    image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
    if image is None or mask is None:
        raise ValueError(
            f"CWFID image {image_path} or mask {mask_path} is missing or unreadable; see {source / 'README.md'}"
        )
    visual = image[:, :, ::-1]  # RGB: R = B = red, G = NIR
    nir = image[:, :, 1]
    vegetation = np.where(mask == 0, 255, 0).astype(np.uint8)
    if scale < 1:
        size = scaled_size(image.shape, scale)
        visual = cv2.resize(visual, size, interpolation=cv2.INTER_AREA)
        nir = cv2.resize(nir, size, interpolation=cv2.INTER_AREA)
        vegetation = cv2.resize(vegetation, size, interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(visual), np.ascontiguousarray(nir), vegetation


def link_subset(scenes: Path, target: Path, names: list[str]) -> Path:
    """A scene folder holding hard links to ``names`` of ``scenes`` (copies where links fail)."""
    for scene in discover_scenes(scenes):
        if scene.name not in names:
            continue
        for kind, path in (("visual", scene.visual), ("ir", scene.ir), ("masks", scene.mask)):
            destination = target / kind / path.name
            destination.parent.mkdir(parents=True, exist_ok=True)
            destination.unlink(missing_ok=True)
            try:
                os.link(path, destination)
            except OSError:
                destination.write_bytes(path.read_bytes())
    return target


def choose_threshold(
    classifier,
    scenes: Path,
    *,
    window: int,
    stride: int,
    batch_size: int,
    label_region: int | None = None,
) -> dict:
    """The DeepFuseNet probability threshold of highest pooled IoU on ``scenes`` (validation)."""
    from deepfusenet.runtime.windowed_inference import progress
    from deepfusenet.scenes.scene_masks import scene_probability_map
    from preprocessing import metrics

    found = discover_scenes(scenes)
    probabilities, truths = [], []
    for scene in progress(found, len(found), "validation scenes", enabled=True):
        probabilities.append(
            scene_probability_map(
                classifier,
                scene,
                window=window,
                stride=stride,
                batch_size=batch_size,
                label_region=label_region,
            )
        )
        truths.append(read_mask(scene.mask))
    grid = np.round(np.arange(0.05, 0.951, 0.05), 2)
    ious = [metrics.pooled_metrics([p > t for p in probabilities], truths)["iou"] for t in grid]
    best = int(np.nanargmax(ious))
    return {
        "threshold": float(grid[best]),
        "val_iou": float(ious[best]),
        "grid": grid.tolist(),
        "val_ious": [float(v) for v in ious],
    }


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The :class:`~deepfusenet.training.trainer.TrainConfig` of step 3 (module docstring)."""
    from deepfusenet.training.trainer import DEFAULT_EPOCHS, RECIPE_STAGES, TrainConfig

    work = args.work
    return TrainConfig(
        data=str(work / "patches"),
        out=str(work / "run"),
        stages=list(args.stages),
        epochs={  # as train.py: the recipe sets the epochs of its fits unless given
            **{stage: n for stage, n in DEFAULT_EPOCHS.items() if stage not in RECIPE_STAGES},
            **{stage: getattr(args, f"{stage}_epochs") for stage in TRAIN_EPOCHS},
        },
        batch_size=TRAIN_BATCH_SIZE,
        image_size=args.image_size,
        weights=args.weights,
        augmented_copies=args.augmented_copies,
    )


def train(config: TrainConfig) -> int:
    """Run :func:`~deepfusenet.training.trainer.run_training`; 0, or 2 with the error printed."""
    # tf.function retracing notices (one predict per split/stream) are expected, not a problem
    logging.getLogger("tensorflow").setLevel(logging.ERROR)
    from deepfusenet.data.dataset import DatasetError
    from deepfusenet.models.backbone import WeightsUnavailableError
    from deepfusenet.training.trainer import run_training

    try:
        run_training(config)
    except (WeightsUnavailableError, DatasetError, ValueError) as error:
        print(f"error: training failed: {error}", file=sys.stderr)
        return 2
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m deepfusenet.scenes.cwfid_experiment``."""
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.scenes.cwfid_experiment",
        description="Table 24 on CWFID: DeepFuseNet (HED edge-detection VGG16 weights) against NDVI/MNDVI.",
    )
    parser.add_argument(
        "--work", type=Path, required=True, help="folder for scenes, patches, run, compare"
    )
    parser.add_argument("--cwfid", type=Path, default=CWFID)
    parser.add_argument(
        "--weights", default=str(HED_WEIGHTS), help=f"backbone weights (default: {WEIGHTS_NOTE})"
    )
    parser.add_argument(
        "--scale", type=float, default=0.5, help="shrink frames by this factor first"
    )
    parser.add_argument(
        "--window", type=int, default=24, help="window side in (scaled) scene pixels"
    )
    parser.add_argument("--stride", type=int, default=12, help="window step for patches and masks")
    parser.add_argument("--image-size", type=int, default=32, help="network input side")
    parser.add_argument(
        "--max-per-class",
        type=int,
        default=800,
        help="training windows per class (val/test: 3/8 of it)",
    )
    parser.add_argument("--min-purity", type=float, default=0.0)
    parser.add_argument(
        "--label-region",
        type=int,
        help="label windows by their central N x N pixels and pool masks over the same centres",
    )
    parser.add_argument("--batch-size", type=int, default=64)
    training = parser.add_argument_group("training (deepfusenet.training.trainer.run_training)")
    training.add_argument(
        "--stages",
        nargs="+",
        default=list(TRAIN_STAGES),
        choices=["bottleneck", "autoencoder", "finetune", "fuse"],
        help="training stages",
    )
    for stage, epochs in TRAIN_EPOCHS.items():
        training.add_argument(
            f"--{stage}-epochs", type=int, default=epochs, help=f"epochs of the {stage} stage"
        )
    training.add_argument(
        "--augmented-copies", type=int, default=1, help="augmented passes cached for fine-tuning"
    )
    parser.add_argument("--skip-train", action="store_true", help="reuse WORK/run")
    parser.add_argument(
        "--segmenter",
        type=Path,
        help="also score this dense segmenter (run folder, .keras or .onnx) on the test scenes",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """CLI entry point (module docstring); returns the exit code (2: unusable input, named)."""
    args = build_parser().parse_args(argv)
    try:
        return _experiment(args)
    except ValueError as error:  # SceneError and the readers' errors name the files
        print(f"error: {error}", file=sys.stderr)
        return 2


def _experiment(args: argparse.Namespace) -> int:
    work = args.work
    record: dict = {
        "weights": args.weights,
        "weights_note": WEIGHTS_NOTE if Path(args.weights) == HED_WEIGHTS else "",
        "settings": vars(args) | {"work": str(work), "cwfid": str(args.cwfid)},
        "seconds": {},
    }
    started = time.perf_counter()
    names = convert_cwfid(args.cwfid, work / "scenes", scale=args.scale)
    splits = parse_split_spec(SPLIT, names)
    link_subset(work / "scenes", work / "scenes_train", splits["train"])
    link_subset(work / "scenes", work / "scenes_val", splits["val"])
    link_subset(work / "scenes", work / "scenes_test", splits["test"])
    record["seconds"]["convert"] = time.perf_counter() - started

    started = time.perf_counter()
    manifest = build_patches(
        work / "scenes",
        work / "patches",
        window=args.window,
        stride=args.stride,
        splits=splits,
        min_purity=args.min_purity,
        label_region=args.label_region,
        max_per_class={
            "train": args.max_per_class,
            "val": 3 * args.max_per_class // 8,
            "test": 3 * args.max_per_class // 8,
        },
        patch_size=args.image_size,
        overwrite=True,
    )
    record["patch_counts"] = manifest["counts"]
    record["seconds"]["patches"] = time.perf_counter() - started
    print(f"patches: {manifest['counts']}", flush=True)

    config = train_config(args)
    record["train_config"] = asdict(config)
    if not args.skip_train:
        started = time.perf_counter()
        print(f"training into {config.out}", flush=True)
        code = train(config)
        record["seconds"]["train"] = time.perf_counter() - started
        if code != 0:
            return code

    from deepfusenet.scenes.compare import (
        choose_segmenter_threshold,
        compare_scenes,
        load_segmenter,
    )
    from deepfusenet.scenes.scene_masks import load_classifier
    from preprocessing.threshold_fit import fit_index_thresholds

    segmenter = None
    if args.segmenter is not None:
        segmenter = load_segmenter(args.segmenter)
        if segmenter.threshold is None:
            segmenter = choose_segmenter_threshold(segmenter, work / "scenes_val")

    classifier = load_classifier(work / "run")
    started = time.perf_counter()
    record["operating_point"] = choose_threshold(
        classifier,
        work / "scenes_val",
        window=args.window,
        stride=args.stride,
        batch_size=args.batch_size,
        label_region=args.label_region,
    )
    record["seconds"]["choose_threshold"] = time.perf_counter() - started
    print(
        f"operating point from validation scenes: {record['operating_point']['threshold']} (val IoU {record['operating_point']['val_iou']:.4f})",
        flush=True,
    )
    started = time.perf_counter()
    result = compare_scenes(
        classifier,
        work / "scenes_test",
        work / "compare",
        window=args.window,
        stride=args.stride,
        threshold=record["operating_point"]["threshold"],
        batch_size=args.batch_size,
        label_region=args.label_region,
        index_threshold=0.3,
        index_name="NDVI",
        show_progress=True,
        segmenter=segmenter,
        fitted_thresholds=fit_index_thresholds(work / "scenes_train"),
    )
    record["seconds"]["compare"] = time.perf_counter() - started
    record["test_pooled"] = {m: row["pooled"] for m, row in result["methods"].items()}
    write_json_atomic(work / "experiment.json", record, indent=2, default=str)
    from deepfusenet.scenes.compare import format_table

    print(format_table(result))
    print(f"wrote {work}/experiment.json and {work}/compare/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
