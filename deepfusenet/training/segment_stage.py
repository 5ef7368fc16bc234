"""Training the dense segmenter on scene datasets: loss, best-by-IoU checkpoint, threshold, metrics.

:func:`train_segmenter` runs one stage end to end:

1. scenes split by scene (:func:`deepfusenet.data.scene_pipeline.split_scene_frames`); ``val``
   and ``test`` splits are required (the threshold is chosen on ``val``, metrics come from
   ``test``);
2. training on random augmented crops (:func:`~deepfusenet.data.scene_pipeline.training_dataset`,
   optional modality dropout) with Adam and :class:`BceDiceLoss` (binary cross-entropy + soft
   Dice: the Dice term counts the thin, rare vegetation pixels as much as the soil around them);
3. after every epoch :class:`ValidationIoU` predicts the FULL validation frames, computes the
   pooled IoU at 0.5 and saves the model of the best epoch (``segmenter_best.keras``); every
   epoch is checkpointed with its optimizer state (:mod:`deepfusenet.training.checkpointing`), so
   ``resume=True`` continues an interrupted run after its last finished epoch; each epoch's crops,
   augmentation and modality dropout are drawn from (seed, epoch) alone, so a resumed run ends
   as an uninterrupted one would (with deterministic ops);
4. the operating threshold is the grid value of highest pooled IoU on the validation frames;
5. pooled TPR, FPR, precision, IoU, F1 (and FP/TP) on the full test frames at that threshold
   (:mod:`preprocessing.metrics`); curves and overlays go to ``OUT/plots/``; the best model is
   saved atomically as ``OUT/segmenter.keras``.

The model is ``config.arch``'s (:data:`~deepfusenet.training.run_info.SEGMENTER_ARCHS`):
``vgg16`` (:func:`deepfusenet.models.segmenter.build_segmenter`, with ``weights``,
``encoder_blocks`` and ``freeze_blocks``) or ``compact``
(:func:`deepfusenet.models.compact_segmenter.build_compact_segmenter`, from scratch). Each
epoch's crops are drawn up front (``training_dataset(..., steps=steps_per_epoch)``).

Binary masks only in this stage (the model itself also builds a softmax over class ids).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import keras
import numpy as np
from matplotlib.figure import Figure

from deepfusenet.data.augment import AugmentParams
from deepfusenet.data.modality_dropout import check_probability
from deepfusenet.data.scene_pipeline import (
    DEFAULT_AUGMENT,
    SceneFrames,
    split_scene_frames,
    training_dataset,
)
from deepfusenet.models.compact_segmenter import build_compact_segmenter
from deepfusenet.models.model_io import load_model, save_model
from deepfusenet.models.segmenter import build_segmenter
from deepfusenet.models.segmenter_loss import BceDiceLoss
from deepfusenet.training.checkpointing import checkpoint_state, epoch_seed, fit_resumable
from deepfusenet.training.run_info import SEGMENTER_ARCHS
from deepfusenet.training.trainer import configure_precision
from preprocessing import metrics
from preprocessing.figures import save_figure
from preprocessing.registration_file import read_registration
from preprocessing.scene_io import overlay

MODEL_FILE = "segmenter.keras"
BEST_FILE = "segmenter_best.keras"
CHECKPOINT_NAME = "segmenter"
#: The name the training crops' per-epoch seeds are derived under (checkpointing.epoch_seed).
CROPS_SEED_NAME = "segmenter/crops"
#: Threshold grid searched on the validation frames (as the window classifier's, cwfid_experiment).
THRESHOLD_GRID = tuple(float(t) for t in np.round(np.arange(0.05, 0.951, 0.05), 2))


def check_segmenter_arch(arch: str) -> str:
    """``arch`` if it is one of :data:`SEGMENTER_ARCHS`, else a ValueError saying how to fix it."""
    if arch not in SEGMENTER_ARCHS:
        raise ValueError(
            f"--segmenter-arch {arch!r}: expected one of {', '.join(SEGMENTER_ARCHS)} (vgg16: two "
            "VGG16 encoders; compact: light encoders trained from scratch, ~5.7 GFLOP per "
            "640x480 pair)"
        )
    return arch


@dataclass(frozen=True)
class SegmentConfig:
    """Settings of :func:`train_segmenter` (the future ``train.py --stages segment`` options).

    Attributes
    ----------
    scenes : scene-layout folder (``visual/``, ``ir/``, ``masks/``)
    out : output folder (models, ``checkpoints/``, ``plots/``)
    split : scenes per split, e.g. ``train:1-14,val:15-17,test:18-20``
    arch : the architecture, one of :data:`SEGMENTER_ARCHS`
    weights : ``imagenet``, ``none`` or a VGG16 weights path (``vgg16`` only; ``compact`` trains
        from scratch)
    encoder_blocks, freeze_blocks : see :func:`deepfusenet.models.segmenter.build_segmenter`
        (``vgg16`` only)
    crop, batch_size : training crops (pixels) and crops per step
    epochs, steps_per_epoch : length of training
    learning_rate : Adam's
    dice_weight : weight of the soft-Dice term of the loss
    modality_dropout : chance in [0, 1] that a training sample loses one stream
    precision : ``fp32`` or ``bf16`` (mixed bfloat16)
    resume : continue after the last finished epoch of ``out/checkpoints``
    seed : initialisation; with the epoch, each epoch's crops, augmentation, modality dropout
    augment : augmentation ranges, or None
    overlays : number of test frames drawn in ``plots/``
    registration : a ``reg.json`` (``python -m preprocessing.register``) warping every thermal
        frame onto its visual frame before training and scoring; None: the frames as stored
    """

    scenes: Path
    out: Path
    split: str = "train:1-14,val:15-17,test:18-20"
    arch: str = "vgg16"
    weights: str = "none"
    encoder_blocks: int = 4
    freeze_blocks: int = 0
    crop: int = 256
    batch_size: int = 8
    epochs: int = 10
    steps_per_epoch: int = 50
    learning_rate: float = 1e-3
    dice_weight: float = 1.0
    modality_dropout: float = 0.0
    precision: str = "fp32"
    resume: bool = False
    seed: int = 0
    augment: AugmentParams | None = field(default=DEFAULT_AUGMENT)
    overlays: int = 3
    registration: Path | None = None


def describe_arch(config: SegmentConfig) -> str:
    """One line naming the architecture that ``config`` trains, for the console."""
    if check_segmenter_arch(config.arch) == "compact":
        return "compact segmenter (5.7 GFLOP per 640x480 pair), trained from scratch"
    return (
        f"vgg16 segmenter ({config.encoder_blocks} VGG16 blocks per stream, the lowest "
        f"{config.freeze_blocks} frozen, weights {config.weights})"
    )


def build_stage_segmenter(config: SegmentConfig) -> keras.Model:
    """The untrained segmenter of ``config.arch`` (vgg16: with its weights and blocks)."""
    if check_segmenter_arch(config.arch) == "compact":
        return build_compact_segmenter()
    return build_segmenter(
        weights=config.weights,
        encoder_blocks=config.encoder_blocks,
        freeze_blocks=config.freeze_blocks,
    )


def predict_probabilities(model: keras.Model, frames: list[SceneFrames]) -> list[np.ndarray]:
    """(H, W) float32 vegetation probability of each full frame (one frame per call)."""
    return [
        np.asarray(model.predict(frame.inputs(), verbose=0), np.float32)[0, ..., 0]
        for frame in frames
    ]


def _truths(frames: list[SceneFrames]) -> list[np.ndarray]:
    return [frame.mask != 0 for frame in frames]


def choose_threshold(
    probabilities: list[np.ndarray],
    truths: list[np.ndarray],
    grid: tuple[float, ...] = THRESHOLD_GRID,
) -> dict:
    """The grid threshold of highest pooled IoU (``probability > threshold`` = vegetation).

    Returns
    -------
    dict: ``threshold``, ``iou`` (pooled, at it), ``grid``, ``ious`` (pooled IoU per grid value).
    """
    ious = [metrics.pooled_metrics([p > t for p in probabilities], truths)["iou"] for t in grid]
    best = int(np.nanargmax(np.nan_to_num(ious, nan=-1.0)))
    return {
        "threshold": float(grid[best]),
        "iou": float(ious[best]),
        "grid": list(grid),
        "ious": [float(v) for v in ious],
    }


class ValidationIoU(keras.callbacks.Callback):
    """Pooled IoU at 0.5 on the full validation frames each epoch; keeps the best epoch's model.

    Writes ``logs["val_iou"]`` (so the epoch checkpoint records it) and saves the model to
    ``best_path`` when the IoU beats every earlier epoch (``best`` from a resumed history).
    """

    def __init__(
        self,
        frames: list[SceneFrames],
        best_path: Path,
        *,
        best: float = -1.0,
        epochs: int,
        log: Callable[[str], None] = print,
    ):
        super().__init__()
        self.frames, self.truths = frames, _truths(frames)
        self.best_path, self.best, self.epochs, self.log = Path(best_path), best, epochs, log
        self.started = time.perf_counter()

    def on_epoch_begin(self, epoch, logs=None):
        self.started = time.perf_counter()

    def on_epoch_end(self, epoch, logs=None):
        logs = logs if logs is not None else {}
        probabilities = predict_probabilities(self.model, self.frames)
        iou = metrics.pooled_metrics([p > 0.5 for p in probabilities], self.truths)["iou"]
        logs["val_iou"] = float(iou)
        improved = bool(np.isfinite(iou) and iou > self.best)
        if improved:
            self.best = float(iou)
            save_model(self.model, self.best_path)
        self.log(
            f"  segment epoch {epoch + 1}/{self.epochs}: loss {logs.get('loss', float('nan')):.4f}"
            f"  val IoU {iou:.4f}{'  (best, saved)' if improved else ''}"
            f"  {time.perf_counter() - self.started:.1f} s"
        )


def _plot_curves(history: dict, threshold: dict, path: Path) -> Path:
    figure = Figure(figsize=(13, 4))
    loss_axis, iou_axis, threshold_axis = figure.subplots(1, 3)
    for axis, key in ((loss_axis, "loss"), (iou_axis, "val_iou")):
        values = history.get(key, [])
        axis.plot(np.arange(1, len(values) + 1), values, "-o")
        axis.set_xlabel("epoch")
        axis.set_ylabel(key.replace("val_iou", "validation pooled IoU (threshold 0.5)"))
        axis.grid(True, alpha=0.3)
    threshold_axis.plot(threshold["grid"], threshold["ious"], "-o")
    threshold_axis.axvline(threshold["threshold"], color="k", linestyle="--")
    threshold_axis.set_xlabel("probability threshold")
    threshold_axis.set_ylabel("validation pooled IoU")
    threshold_axis.set_title(f"chosen {threshold['threshold']:.2f} (IoU {threshold['iou']:.3f})")
    threshold_axis.grid(True, alpha=0.3)
    figure.suptitle("dense segmenter: training")
    return save_figure(figure, path, dpi=100, bbox_inches="tight")


def _plot_overlay(frame: SceneFrames, pred: np.ndarray, iou: float, path: Path) -> Path:
    figure = Figure(figsize=(12, 4.5))
    visual_axis, overlay_axis = figure.subplots(1, 2)
    visual_axis.imshow(frame.visual)
    visual_axis.set_title(f"{frame.name}: visual")
    overlay_axis.imshow(overlay(frame.visual, pred, frame.mask != 0))
    overlay_axis.set_title(f"TP green, FP red, FN blue; IoU {iou:.3f}")
    for axis in (visual_axis, overlay_axis):
        axis.set_axis_off()
    return save_figure(figure, path, dpi=100, bbox_inches="tight")


def _check_config(config: SegmentConfig, split: dict[str, list[SceneFrames]]) -> None:
    missing = [name for name in ("val", "test") if not split.get(name)]
    if missing:
        raise ValueError(
            f"--split {config.split!r} has no {' or '.join(missing)} scenes; the segment stage "
            "chooses its threshold on val and reports metrics on test (e.g. "
            "train:1-14,val:15-17,test:18-20)"
        )
    if int(config.epochs) < 1 or int(config.steps_per_epoch) < 1:
        raise ValueError(
            f"epochs={config.epochs}, steps_per_epoch={config.steps_per_epoch}: both must be >= 1"
        )
    check_probability(config.modality_dropout)
    check_segmenter_arch(config.arch)


def train_segmenter(config: SegmentConfig, log: Callable[[str], None] = print) -> dict:
    """Train, choose the threshold on val, score test (module docstring).

    Parameters
    ----------
    config : :class:`SegmentConfig`
    log : progress printer

    Returns
    -------
    dict with ``model`` (path of ``segmenter.keras``), ``threshold`` (the chosen one and the val
    IoU curve), ``test`` (pooled counts and metrics at the threshold), ``test_per_image``,
    ``history``, ``timings`` (seconds: ``load``, ``train``, ``threshold``, ``test``,
    ``test_per_frame``), ``plots`` and ``config``.

    Raises
    ------
    ValueError
        A bad split (no val/test scenes), bad sizes or options, unreadable scenes.
    """
    timings: dict[str, float] = {}
    out = Path(config.out)
    started = time.perf_counter()
    registration = None if config.registration is None else read_registration(config.registration)
    split = split_scene_frames(config.scenes, config.split, registration=registration)
    _check_config(config, split)
    timings["load"] = time.perf_counter() - started
    log(
        f"segment: {len(split['train'])} train, {len(split['val'])} val, {len(split['test'])} "
        f"test scenes from {config.scenes}"
    )
    log(f"segment: {describe_arch(config)}")
    previous_policy = keras.mixed_precision.dtype_policy()
    configure_precision(config.precision)
    try:
        checkpoints = out / "checkpoints"
        checkpoints.mkdir(parents=True, exist_ok=True)
        state = checkpoint_state(checkpoints, CHECKPOINT_NAME) if config.resume else None
        best_so_far = max(state["history"].get("val_iou", [-1.0])) if state else -1.0

        def epoch_input(epoch: int) -> dict:
            # each epoch's crops, augmentation and modality dropout from (seed, epoch) alone, so
            # that a resumed run trains on the batches an uninterrupted one would
            batches = training_dataset(
                split["train"],
                crop=config.crop,
                batch_size=config.batch_size,
                seed=epoch_seed(config.seed, CROPS_SEED_NAME, epoch),
                augment=config.augment,
                modality_dropout=config.modality_dropout,
                steps=config.steps_per_epoch,  # drawn up front: no from_generator (its docstring)
            )
            return {
                "x": batches,
                "steps_per_epoch": config.steps_per_epoch,
                "shuffle": False,  # the crops are drawn at random already
                "verbose": 0,
            }

        def build() -> keras.Model:
            keras.utils.set_random_seed(int(config.seed))
            model = build_stage_segmenter(config)
            model.compile(
                optimizer=keras.optimizers.Adam(config.learning_rate),
                loss=BceDiceLoss(config.dice_weight),
                jit_compile=False,
            )
            return model

        validation = ValidationIoU(
            split["val"], out / BEST_FILE, best=best_so_far, epochs=config.epochs, log=log
        )
        started = time.perf_counter()
        _, history = fit_resumable(
            build,
            folder=checkpoints,
            name=CHECKPOINT_NAME,
            epochs=config.epochs,
            resume=config.resume,
            fit_kwargs=epoch_input,
            callbacks=[validation],
            log=log,
            seed=config.seed,
        )
        timings["train"] = time.perf_counter() - started
        model = load_model(out / BEST_FILE, compile=False)

        started = time.perf_counter()
        threshold = choose_threshold(
            predict_probabilities(model, split["val"]), _truths(split["val"])
        )
        timings["threshold"] = time.perf_counter() - started
        log(
            f"  threshold {threshold['threshold']:.2f} chosen on val (pooled IoU "
            f"{threshold['iou']:.4f})"
        )

        started = time.perf_counter()
        test_probabilities = predict_probabilities(model, split["test"])
        timings["test"] = time.perf_counter() - started
        timings["test_per_frame"] = timings["test"] / len(split["test"])
        preds = [p > threshold["threshold"] for p in test_probabilities]
        truths = _truths(split["test"])
        test = metrics.pooled_metrics(preds, truths)
        per_image = metrics.per_image_metrics(preds, truths)
        log(
            f"  test (pooled, {len(preds)} frames): IoU {test['iou']:.4f}  TPR {test['tpr']:.4f}  "
            f"FPR {test['fpr']:.4f}  precision {test['precision']:.4f}  F1 {test['f1']:.4f}"
        )
        plots = [str(_plot_curves(history, threshold, out / "plots" / "segment_training.png"))]
        for frame, pred, scores in list(zip(split["test"], preds, per_image, strict=True))[
            : int(config.overlays)
        ]:
            path = out / "plots" / f"segment_overlay_{frame.name}.png"
            plots.append(str(_plot_overlay(frame, pred, scores["iou"], path)))
        model_path = save_model(model, out / MODEL_FILE)
    finally:
        keras.mixed_precision.set_dtype_policy(previous_policy)
    settings = asdict(config)
    settings.update(scenes=str(config.scenes), out=str(config.out))
    settings["registration"] = None if registration is None else registration.summary()
    settings["augment"] = asdict(config.augment) if config.augment is not None else None
    return {
        "model": str(model_path),
        "threshold": threshold,
        "test": test,
        "test_per_image": [
            {"name": f.name, **m} for f, m in zip(split["test"], per_image, strict=True)
        ],
        "history": history,
        "timings": timings,
        "plots": plots,
        "config": settings,
    }
