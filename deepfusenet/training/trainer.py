"""The training run behind ``python train.py``: every stage, in order, into one run folder.

Stages (``--stages``, always run in this order; each reads what earlier stages saved in the run
folder, so a later stage can be run alone on a run that has the earlier ones):

1. ``bottleneck`` (A.11): conv-base features per split, cached; top model per stream ->
   ``bottleneck_{visual,thermal}.keras``.
2. ``autoencoder`` (section 3.3.4): sparse autoencoder per stream -> ``autoencoder_*.keras``;
   SAFE-CNN on the two frozen encoders -> ``safe_cnn.keras``.
3. ``finetune`` (A.13): per stream, head from the bottleneck stage, last conv block unfrozen,
   trained on cached freeze-boundary features of augmented copies -> ``finetune_*.keras``.
4. ``fuse`` (A.14): the two fine-tuned streams merged -> ``deepfusenet.keras`` (a fusion head on
   the frozen streams' embeddings and/or a joint fit with each stream's last block,
   ``history.json["deepfusenet_fusion_joint"]``).

How stages 1, 3 and 4 train (optimisers, rates, epochs, heads, input scaling, best epoch, early
stopping) is the run's recipe (:mod:`deepfusenet.training.recipe`, ``run.json["recipe"]``); each
fit's epochs and restored best epoch go into ``metrics.json[<model>]["fit"]``.
5. ``segment``: the dense two-stream segmenter (:mod:`deepfusenet.training.segment_stage`) on a
   scene dataset, split by scene -> ``segmenter.keras``; its threshold (chosen on the validation
   scenes), crop, modality dropout, precision and split go into ``run.json``. It needs none of
   the patch stages (``--stages segment`` runs alone).

Before the patch stages, the run's baseline: a linear probe (logistic regression) on the pooled
frozen conv-base features of each stream and of both (:mod:`deepfusenet.training.linear_probe`),
in ``metrics.json["linear_probe"]`` and printed beside every stage's test accuracy; SAFE-CNN
is shown beside the probes of its own frozen features first, the encoders' pooled codes
(``metrics.json["linear_probe"]["safe_codes"]``, fitted in the autoencoder stage).

Every fit checkpoints after each epoch (:mod:`deepfusenet.training.checkpointing`); ``resume=True``
skips finished stages and continues an unfinished one from its last finished epoch.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import keras
import numpy as np

from deepfusenet.models.autoencoder import (
    build_autoencoder,
    build_safe_cnn,
    compile_autoencoder,
    encoder_from_autoencoder,
    init_safe_cnn_from_probe,
    reconstruction_target,
    safe_codes,
    set_code_norm,
)
from deepfusenet.models.backbone import (
    AUTO,
    STREAMS,
    WeightsChoice,
    build_conv_base,
    freeze_lower_layers,
    input_preprocess_layer,
    resolve_weights,
    split_at_freeze_boundary,
    validate_backbone_name,
    validate_weights,
)
from deepfusenet.models.bottleneck import (
    build_feature_extractor,
    build_top_model,
    classifier_targets,
    compile_classifier,
    compute_features,
    copy_head_weights,
    set_feature_norm,
)
from deepfusenet.models.finetune import (
    build_stream_model,
    build_trainer,
    copy_trainer_weights,
)
from deepfusenet.models.fusion import (
    FUSION_HEAD,
    JOINT_TRAINER,
    boundary_embedding,
    build_deepfusenet,
    build_fusion_head,
    build_joint_trainer,
    build_probability_fusion_head,
    copy_joint_weights,
    init_fusion_from_streams,
)
from deepfusenet.models.model_io import load_model, save_model
from deepfusenet.models.probe_head import init_head_from_probe
from deepfusenet.runtime.hardware import read_cpu
from deepfusenet.training.best_epoch import BestEpoch, best_record_path, restore_best
from deepfusenet.training.checkpointing import CheckpointMissingError, fit_resumable
from deepfusenet.training.evaluation import evaluate_probabilities
from deepfusenet.training.feature_cache import FeatureCache, model_weights_digest
from deepfusenet.training.linear_probe import (
    PROBES,
    SAFE_CODES,
    SAFE_CODES_NOTE,
    linear_probes,
    probe_coefficients,
    probe_text,
    stage_probe_text,
    summary_lines,
)
from deepfusenet.training.plots import plot_confusion, plot_training_curves
from deepfusenet.training.precision import resolve_precision
from deepfusenet.training.probe_weights import (
    PROBE_WEIGHTS_FILE,
    ProbeWeights,
    load_probe_weights,
    save_probe_weights,
)
from deepfusenet.training.recipe import (
    FitRecipe,
    Recipe,
    RecipeOptions,
    resolve_recipe,
    stream_epochs,
)
from deepfusenet.training.run_folder import RunFolder, read_json, write_json
from deepfusenet.training.run_info import RUN_FILE, SEGMENT_FIELDS, SEGMENTER_ARCHS, RunInfo
from deepfusenet.training.strategy import make_strategy
from preprocessing import image_io

STAGES = ("bottleneck", "autoencoder", "finetune", "fuse", "segment")
# the stages of the window classifier; TrainConfig's default (train.py's default adds segment)
PATCH_STAGES = STAGES[:4]
PRECISIONS = ("fp32", "bf16")
#: ``--precision`` values (``auto``: :func:`deepfusenet.training.precision.resolve_precision`)
PRECISION_REQUESTS = ("auto", *PRECISIONS)
#: batch size of what no recipe fit sets (feature extraction, autoencoders, SAFE-CNN)
DEFAULT_BATCH_SIZE = 16
#: the stages whose fits the recipe sets (:mod:`deepfusenet.training.recipe`)
RECIPE_STAGES = ("bottleneck", "finetune", "fuse", "safe_cnn")
# checkpoint names of each stage (removed once the stage is finished)
STAGE_MODELS = {
    "bottleneck": ["bottleneck_visual", "bottleneck_thermal"],
    "autoencoder": ["autoencoder_visual", "autoencoder_thermal", "safe_cnn"],
    "finetune": ["finetune_visual", "finetune_thermal"],
    "fuse": [FUSION_HEAD, JOINT_TRAINER],
    "segment": ["segmenter"],
}
DEFAULT_EPOCHS = {
    "bottleneck": 10,
    "autoencoder": 20,
    "safe_cnn": 20,
    "finetune": 4,
    "fuse": 10,
    "segment": 8,
}
NON_VEGETATION = "non_vegetation"
# settings a resumed run must share with the run it continues
RESUME_INVARIANTS = (
    "image_size",
    "backbone",
    "weights",
    "precision",
    "seed",
    "augmented_copies",
    "recipe",
    "head",
    "thesis_slips",
)
#: the recipe of a run whose args.json predates recipes (what train.py trained then)
RECIPE_BEFORE_RECIPES = "legacy"
# ... and, when the run has the segment stage, these
SEGMENT_RESUME_INVARIANTS = (
    "segmenter_arch",
    "segment_scenes",
    "segment_split",
    "crop",
    "segment_batch_size",
    "segment_steps",
    "encoder_blocks",
    "freeze_blocks",
    "modality_dropout",
    "segment_precision",
    "registration",
)
# files a finished stage no longer needs (beside its checkpoints)
STAGE_LEFTOVERS = {"segment": ["segmenter_best.keras"]}
# the manifest deepfusenet.scenes.scene_patches.build_patches writes into a scene-built dataset
PATCHES_MANIFEST = "patches.json"


@dataclass
class TrainConfig:
    """Resolved settings of a run (``args.json`` holds them).

    ``recipe`` (:mod:`deepfusenet.training.recipe`) sets the fits of the bottleneck, finetune and
    fuse stages; ``epochs`` entries of those stages, ``batch_size``, ``head``, ``weight_decay``,
    ``label_smoothing``, ``patience`` and ``fuse_last_block`` override it where given (``None`` /
    absent: the recipe's value). The dataclass keeps the ``legacy`` recipe as its default, so
    code building a TrainConfig trains as before; train.py's default is ``kit``.
    """

    data: str
    out: str
    stages: list[str] = field(default_factory=lambda: list(PATCH_STAGES))
    epochs: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_EPOCHS))
    batch_size: int | None = DEFAULT_BATCH_SIZE
    image_size: int = 224
    weights: str = AUTO
    backbone: str = "vgg16"
    precision: str = "fp32"
    seed: int = 0
    resume: bool = False
    vegetation_classes: list[str] | None = None
    strategy: str = "default"
    cache_dir: str | None = None
    augmented_copies: int = 3
    sparsity_target: float = 0.05
    sparsity_weight: float = 3.0
    code_input_size: int = 64
    deterministic: bool = True
    verbose: int = 2
    # the segment stage (deepfusenet.training.segment_stage.SegmentConfig)
    segment_scenes: str | None = None
    segment_split: str | None = None
    crop: int = 128
    segment_batch_size: int = 8
    segment_steps: int = 25
    # --segmenter-arch (deepfusenet.training.run_info.SEGMENTER_ARCHS; compact by the measured
    # choice of issue 27, docs/benchmarks.md); the VGG16 options below (encoder_blocks,
    # freeze_blocks) and --backbone/--weights apply to vgg16 only
    segmenter_arch: str = "compact"
    encoder_blocks: int = 3
    freeze_blocks: int = 2
    modality_dropout: float = 0.0
    segment_precision: str = "auto"
    # reg.json warping the segment stage's thermal frames onto the visual ones (None: as stored)
    registration: str | None = None
    # stages whose checkpoints are dropped so that they start again from epoch 0 (--restart-stage)
    restart_stages: list[str] = field(default_factory=list)
    # the training recipe and the options that override its values (None: the recipe's)
    recipe: str = RECIPE_BEFORE_RECIPES
    head: str | None = None
    weight_decay: float | None = None
    # --bottleneck-weight-decays: the bottleneck heads' weight decay chosen on val among these
    bottleneck_weight_decays: list[float] | None = None
    label_smoothing: float | None = None
    patience: int | None = None
    fuse_last_block: bool | None = None
    thesis_slips: bool = False
    # --probe-init / --no-probe-init: the bottleneck heads start as the linear probe
    probe_init: bool | None = None


class RunError(ValueError):
    """A run cannot start or continue as asked (message says why and what to do)."""


def _log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def _source_digest(*modules: str) -> str:
    """sha256 of the named kit modules' source (augmented features depend on the pipeline code)."""
    digest = hashlib.sha256()
    for module in modules:
        digest.update(Path(importlib.util.find_spec(module).origin).read_bytes())
    return digest.hexdigest()[:16]


def _patches_manifest(path: Path) -> dict | None:
    """A scene dataset's ``patches.json``, or None when the dataset has none (plants18 data)."""
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise RunError(f"{path} is not readable JSON: {error}") from None
    if not isinstance(manifest, dict):
        raise RunError(f"{path} must hold a JSON object (the scene dataset's manifest)")
    return manifest


def dataset_registration(data: str | Path) -> dict | None:
    """The reg.json document the windows of a scene-built dataset were cut with, or None.

    ``scene_patches --registration`` keeps it in ``patches.json`` (``registration.document``), so
    a window classifier trained on those windows records it in run.json, its export in the ONNX
    metadata, and the runtime warps the thermal frames the same way by default.
    """
    manifest = _patches_manifest(Path(data) / PATCHES_MANIFEST)
    recorded = (manifest or {}).get("registration")
    return recorded.get("document") if isinstance(recorded, dict) else None


def dataset_label_region(data: str | Path) -> int | None:
    """The label region of a scene-built dataset, from its ``patches.json``; ``None`` otherwise.

    Parameters
    ----------
    data : the dataset root; a root built by :func:`deepfusenet.scenes.scene_patches.build_patches`
        holds ``patches.json`` with ``window`` and ``label_region`` (scene pixels)

    Returns
    -------
    int or None
        The side of the window centre that labelled each training window; ``None`` when there is
        no ``patches.json`` (plants18 data) or when whole windows were labelled (``label_region``
        null or equal to ``window``), so later masks pool whole windows as this run's labels did.

    Raises
    ------
    RunError
        ``patches.json`` is not readable JSON, or its ``window`` / ``label_region`` are not
        positive integers (the message names the file).
    """
    path = Path(data) / PATCHES_MANIFEST
    manifest = _patches_manifest(path)
    if manifest is None:
        return None
    window, region = manifest.get("window"), manifest.get("label_region")
    for name, value in (("window", window), ("label_region", region)):
        if value is not None and (
            not isinstance(value, int) or isinstance(value, bool) or value < 1
        ):
            raise RunError(f"{path}: {name} must be a positive integer or null, got {value!r}")
    return None if region is None or region == window else region


def default_scene_split(names: list[str]) -> str:
    """The segment stage's split when ``--split`` is not given: by scene layout, the last ones test.

    Scenes are grouped by their number (the last run of digits of the name, so the day and the
    night rendering of one plants18 layout, ``scene_007_day`` and ``scene_007_night``, stay in one
    split); the last eighth of the numbers (at least one) is ``test``, the eighth before it
    ``val``, the rest ``train``. Scenes are named in the spec, so numbers shared by several scenes
    are no problem for :func:`deepfusenet.scenes.scene_patches.parse_split_spec`.

    Parameters
    ----------
    names : the scene names (:func:`preprocessing.scene_io.discover_scenes`)

    Returns
    -------
    str : a ``--split`` spec of scene names, ``train:a,b,...,val:...,test:...``

    Raises
    ------
    RunError
        Fewer than 3 scene numbers (a split needs train, val and test scenes), or names without a
        number.

    Examples
    --------
    >>> default_scene_split([f"scene_{i:03d}_{t}" for i in range(3) for t in ("day", "night")])
    'train:scene_000_day,scene_000_night,val:scene_001_day,scene_001_night,test:scene_002_day,scene_002_night'
    """
    from deepfusenet.scenes.scene_patches import scene_numbers

    numbers = scene_numbers(names)
    unnumbered = sorted(set(names) - set(numbers))
    layouts = sorted(set(numbers.values()))
    if unnumbered or len(layouts) < 3:
        raise RunError(
            f"the segment stage's default split needs >= 3 numbered scenes; got {len(layouts)} "
            f"numbers{f' and scenes without one {unnumbered[:3]}' if unnumbered else ''}; pass "
            "--split train:...,val:...,test:... (scene numbers, ranges or names)"
        )
    held_out = max(1, round(len(layouts) / 8))
    parts = {
        "train": layouts[: -2 * held_out],
        "val": layouts[-2 * held_out : -held_out],
        "test": layouts[-held_out:],
    }
    return ",".join(
        f"{split}:" + ",".join(sorted(name for name in numbers if numbers[name] in members))
        for split, members in parts.items()
    )


def configure_precision(precision: str) -> None:
    """Set the global Keras dtype policy: ``float32`` or ``mixed_bfloat16`` (``auto`` resolved
    first, :func:`~deepfusenet.training.precision.resolve_precision`)."""
    if precision not in PRECISION_REQUESTS:
        raise RunError(f"--precision {precision!r}: expected one of {PRECISION_REQUESTS}")
    precision = resolve_precision(precision)
    keras.mixed_precision.set_dtype_policy("mixed_bfloat16" if precision == "bf16" else "float32")


def configure_determinism(seed: int, deterministic: bool) -> None:
    """Seed Python, NumPy and TensorFlow; make TF ops deterministic (same machine, same result)."""
    keras.utils.set_random_seed(int(seed))
    if deterministic:
        import tensorflow as tf

        tf.config.experimental.enable_op_determinism()


class Training:
    """One run: the dataset, the run folder, the caches, and one method per stage."""

    def __init__(self, config: TrainConfig, log: Callable[[str], None] = _log):
        from deepfusenet.data.dataset import discover, fingerprint

        self.config = config
        self.log = log
        self.run = RunFolder(config.out)
        self.backbone = validate_backbone_name(config.backbone)
        unknown = sorted(set(config.stages) - set(STAGES))
        if unknown or not config.stages:
            raise RunError(f"--stages {config.stages}: expected a subset of {list(STAGES)}")
        bad_restart = sorted(set(config.restart_stages) - set(STAGES))
        if bad_restart:
            raise RunError(f"--restart-stage {bad_restart}: expected stages of {list(STAGES)}")
        self.precision = self._resolve_precision(config.precision)
        self.segment_precision = self._resolve_precision(
            config.segment_precision, option="--segment-precision", recorded="segment_precision"
        )
        self.recipe = self._resolve_recipe()
        self.weights_choice = self._resolve_weights(validate_weights(config.weights))
        self.weights = self.weights_choice.resolved
        self.stages = [stage for stage in STAGES if stage in config.stages]
        self.dataset = discover(config.data)
        self.classes = list(self.dataset.classes)
        self.vegetation_classes = self._vegetation_classes(config.vegetation_classes)
        self.data_fingerprint = fingerprint(self.dataset)
        self.label_region = dataset_label_region(config.data)
        self.data_registration = dataset_registration(config.data)
        self.cache_root = Path(config.cache_dir) if config.cache_dir else self.run.root / "cache"
        self._arrays: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._probe_weights: dict[str, ProbeWeights] | None = None
        self.metrics = read_json(self.run.root / "metrics.json", {}) if config.resume else {}
        self.history = read_json(self.run.root / "history.json", {}) if config.resume else {}
        # run.json's segment_* facts, set once the segment stage has finished
        self.segment_facts: dict = {}
        self.segment_names = self._segment_split() if "segment" in self.stages else None

    # ----------------------------------------------------------------------------- set-up
    def _resolve_precision(
        self, requested: str, *, option: str = "--precision", recorded: str = "precision"
    ) -> str:
        """``fp32``/``bf16``; ``auto`` by the CPU, but a resumed run keeps its run.json's."""
        if requested not in PRECISION_REQUESTS:
            raise RunError(f"{option} {requested!r}: expected one of {PRECISION_REQUESTS}")
        run_file = self.run.root / RUN_FILE
        if self.config.resume and requested == "auto" and run_file.is_file():
            previous = getattr(RunInfo.read(run_file), recorded)
            if previous in PRECISIONS:
                return previous
        return resolve_precision(requested)

    def _precision_change(self, key: str, old: str, new: str) -> str | None:
        """Why a resumed run may not change ``key`` (``precision`` / ``segment_precision``) from
        ``old`` to ``new``, or None when it may: only stages not yet begun (or restarted with
        ``--restart-stage``) take the new precision; finished stages keep what they trained in."""
        run_file = self.run.root / RUN_FILE
        now = self.segment_precision if key == "segment_precision" else self.precision
        if run_file.is_file() and getattr(RunInfo.read(run_file), key) == now:
            return None  # e.g. auto recorded as bf16, bf16 asked for now: nothing changes
        # --precision governs the patch stages, --segment-precision the segment stage
        governed = ["segment"] if key == "segment_precision" else PATCH_STAGES
        begun = [
            stage
            for stage in governed
            if stage in self.stages
            and not self.run.stage_done(stage)
            and stage not in self.config.restart_stages
            and self.run.has_checkpoints(STAGE_MODELS[stage])
        ]
        if not begun:
            return None
        option = "--" + key.replace("_", "-")
        restart = " ".join(f"--restart-stage {stage}" for stage in begun)
        return (
            f"{option} {new!r} (recorded: {old!r}): stage {', '.join(begun)} already began in "
            f"{old}; leave {option} out to finish it as recorded, or restart it in {new} with "
            f"{restart} (its finished epochs are lost)"
        )

    def stage_precisions(self) -> dict[str, str]:
        """``{stage: precision}`` of this run: the recorded ones of finished stages, the
        current ones of the rest (the autoencoders and SAFE-CNN always compute in float32)."""
        run_file = self.run.root / RUN_FILE
        recorded = {}
        if self.config.resume and run_file.is_file():
            recorded = RunInfo.read(run_file).stage_precisions or {}
        precisions = {}
        for stage in self.stages:
            if stage in recorded and self.run.stage_done(stage):
                precisions[stage] = recorded[stage]
            elif stage == "segment":
                precisions[stage] = self.segment_precision
            elif stage == "autoencoder":
                precisions[stage] = "fp32"
            else:
                precisions[stage] = self.precision
        return {**recorded, **precisions}

    def _resolve_recipe(self) -> Recipe:
        """The run's recipe with the explicit options of the config applied."""
        config = self.config
        try:
            recipe = resolve_recipe(
                config.recipe,
                RecipeOptions(
                    epochs={s: config.epochs[s] for s in RECIPE_STAGES if s in config.epochs},
                    batch_size=config.batch_size,
                    head=config.head,
                    weight_decay=config.weight_decay,
                    bottleneck_weight_decays=config.bottleneck_weight_decays,
                    label_smoothing=config.label_smoothing,
                    patience=config.patience,
                    fuse_last_block=config.fuse_last_block,
                    thesis_slips=config.thesis_slips,
                    init_from_probe=config.probe_init,
                ),
            )
        except ValueError as error:
            raise RunError(str(error)) from None
        if recipe.freeze_boundary is not None and self.backbone != "vgg16":
            raise RunError(
                f"--recipe {recipe.name} freezes A.13's VGG16 layers[:16]; use --backbone vgg16 "
                f"or --recipe kit with --backbone {self.backbone}"
            )
        return recipe

    @property
    def batch_size(self) -> int:
        """Batch size of what no recipe fit sets (feature extraction, autoencoders, SAFE-CNN)."""
        return int(self.config.batch_size or DEFAULT_BATCH_SIZE)

    def _resolve_weights(self, requested: str) -> WeightsChoice:
        """``auto`` -> imagenet or none; a resumed run keeps what its run.json recorded."""
        run_file = self.run.root / RUN_FILE
        if self.config.resume and requested == AUTO and run_file.is_file():
            recorded = RunInfo.read(run_file)
            if recorded.weights_requested == AUTO and recorded.weights in ("imagenet", "none"):
                # the same initialisation as the interrupted run, whatever the network says now
                return WeightsChoice(AUTO, recorded.weights)
        return resolve_weights(requested, self.backbone)

    @property
    def weights_label(self) -> str:
        """``imagenet``, ``none``, ``none (ImageNet unavailable)`` or the weights file."""
        return self.weights_choice.label

    def _segment_split(self) -> dict[str, list[str]]:
        """The segment stage's scenes per split, checked before any stage runs."""
        from deepfusenet.scenes.scene_patches import parse_split_spec
        from preprocessing.scene_io import SceneError, discover_scenes

        config = self.config
        if config.segmenter_arch not in SEGMENTER_ARCHS:
            raise RunError(
                f"--segmenter-arch {config.segmenter_arch!r}: expected one of "
                f"{', '.join(SEGMENTER_ARCHS)}"
            )
        if config.segmenter_arch == "vgg16" and self.backbone != "vgg16":
            raise RunError(
                f"--backbone {self.backbone}: the vgg16 segmenter's encoders are VGG16; use "
                "--backbone vgg16, --segmenter-arch compact, or leave segment out of --stages"
            )
        if config.segment_scenes is None:
            raise RunError("the segment stage needs --segment-scenes DIR (visual/, ir/, masks/)")
        sizes = {
            "--crop": config.crop,
            "--segment-batch-size": config.segment_batch_size,
            "--segment-steps": config.segment_steps,
        }
        bad = {option: value for option, value in sizes.items() if int(value) < 1}
        if bad or not 0.0 <= float(config.modality_dropout) <= 1.0:
            raise RunError(
                f"segment options {bad or {'--modality-dropout': config.modality_dropout}}: "
                "--crop, --segment-batch-size and --segment-steps must be positive, "
                "--modality-dropout in [0, 1]"
            )
        try:
            names = [scene.name for scene in discover_scenes(config.segment_scenes)]
        except SceneError as error:
            raise RunError(
                f"the segment stage: {error}; pass --segment-scenes DIR, or --stages without "
                "segment"
            ) from None
        spec = config.segment_split or default_scene_split(names)
        chosen = parse_split_spec(spec, names)
        missing = [split for split in ("train", "val", "test") if not chosen.get(split)]
        if missing:
            raise RunError(
                f"--split {spec!r} selects no {'/'.join(missing)} scenes of "
                f"{config.segment_scenes}; the segment stage trains on train, chooses its "
                "threshold on val and reports test"
            )
        if config.registration is not None:  # a bad reg.json fails before any stage runs
            from preprocessing.registration_file import read_registration

            read_registration(config.registration)
            document = json.loads(Path(config.registration).read_text(encoding="utf-8"))
            if self.data_registration not in (None, document):
                raise RunError(
                    f"--registration {config.registration} differs from the registration the "
                    f"windows of {config.data} were cut with (its {PATCHES_MANIFEST}); run.json "
                    "holds one warp: register both with the same reg.json"
                )
        return {split: chosen[split] for split in ("train", "val", "test")}

    def _vegetation_classes(self, requested: list[str] | None) -> list[str]:
        if requested is None:
            return [name for name in self.classes if name != NON_VEGETATION]
        unknown = sorted(set(requested) - set(self.classes))
        if unknown:
            raise RunError(
                f"--vegetation-classes {unknown} are not classes of {self.config.data} "
                f"(its classes: {self.classes})"
            )
        return [name for name in self.classes if name in requested]

    def prepare_folder(self) -> None:
        """Create/validate the run folder; write ``run.json`` and ``args.json``."""
        root = self.run.root
        if self.config.resume:
            previous = read_json(root / "args.json")
            if previous is None:
                raise RunError(f"--resume: {root} holds no args.json; it is not a train.py run")
            previous = {
                "recipe": RECIPE_BEFORE_RECIPES,
                "head": None,
                "thesis_slips": False,
                # a run from before --segmenter-arch trained the VGG16 segmenter
                "segmenter_arch": "vgg16",
                **previous,
            }
            invariants = RESUME_INVARIANTS
            if "segment" in self.stages:
                invariants += SEGMENT_RESUME_INVARIANTS
            changed = {
                key: (previous.get(key), getattr(self.config, key))
                for key in invariants
                if previous.get(key) != getattr(self.config, key)
            }
            refused = []
            for key in ("precision", "segment_precision"):
                if key in changed:
                    old, new = changed.pop(key)
                    why = self._precision_change(key, old, new)
                    if why:
                        refused.append(why)
                    else:
                        option = "--" + key.replace("_", "-")
                        self.log(
                            f"--resume: {option} {old} -> {new} for the stages not finished yet "
                            "(recorded in run.json stage_precisions)"
                        )
            if refused:
                raise RunError(f"--resume {root}: {'; '.join(refused)}")
            if (root / RUN_FILE).is_file():
                old_run = RunInfo.read(root / RUN_FILE)
                if self.run.stage_done("segment"):
                    self.segment_facts = {
                        name: getattr(old_run, name)
                        for name in SEGMENT_FIELDS
                        if getattr(old_run, name) is not None
                    }
                if old_run.data_fingerprint not in (None, self.data_fingerprint):
                    changed["data_fingerprint"] = (old_run.data_fingerprint, self.data_fingerprint)
            if changed:
                raise RunError(
                    f"--resume {root}: settings differ from the interrupted run {changed}; "
                    "resume with the same settings or start a new run with another --out"
                )
        elif root.exists() and any(root.iterdir()):
            raise RunError(
                f"--out {root} already holds files; pass --resume to continue that run or "
                "choose another --out"
            )
        root.mkdir(parents=True, exist_ok=True)
        write_json(root / "args.json", asdict(self.config))
        self.run_info().write(root / RUN_FILE)

    def run_info(self) -> RunInfo:
        """What ``run.json`` records of this run (:class:`~deepfusenet.training.run_info.RunInfo`)."""
        facts = dict(self.segment_facts)
        if facts.get("registration") is None:  # the warp the dataset's windows were cut with
            facts["registration"] = self.data_registration
        return RunInfo(
            classes=tuple(self.classes),
            vegetation_classes=tuple(self.vegetation_classes),
            image_size=self.config.image_size,
            backbone=self.backbone,
            weights=self.weights,
            weights_requested=self.weights_choice.requested,
            thermal_normalisation=image_io.THERMAL_NORMALISATION,
            data=str(Path(self.config.data).resolve()),
            data_fingerprint=self.data_fingerprint,
            precision=self.precision,
            precision_requested=self.config.precision,
            stage_precisions=self.stage_precisions(),
            hardware=read_cpu().block(),
            recipe=self.recipe.to_dict(),
            seed=self.config.seed,
            stages=tuple(self.stages),
            keras_version=keras.__version__,
            label_region=self.label_region,
            **facts,
        )

    def conv_base(self, stream: str) -> keras.Model:
        """The stream's conv base with the run's weights.

        With ``--weights none`` the random initialisation is re-seeded per stream, so every stage
        (and a resumed run) starts from the same random base the bottleneck stage used.
        """
        if self.weights == "none":
            keras.utils.set_random_seed(self.config.seed * 1009 + STREAMS.index(stream) + 1)
        return build_conv_base(self.backbone, stream, self.config.image_size, weights=self.weights)

    def cache(self, kind: str, **extra) -> FeatureCache:
        """The feature cache of ``kind`` for this dataset / backbone / weights / size / precision.

        ``extra`` must include a digest of the weights that computed the features
        (:func:`~deepfusenet.training.feature_cache.model_weights_digest`): a weights file rewritten in
        place, or a different random initialisation, then gets a new key.
        """
        fields = {
            "kind": kind,
            "data_fingerprint": self.data_fingerprint,
            "backbone": self.backbone,
            "weights": self.weights,
            "image_size": self.config.image_size,
            "precision": self.precision,
            "keras": keras.__version__,
            **extra,
        }
        return FeatureCache(self.cache_root, fields)

    def split_names(self) -> list[str]:
        return [name for name in ("train", "val", "test") if self.dataset.splits.get(name)]

    def arrays(self, split: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(visual, thermal, labels) of a split at the run's image size, loaded once."""
        if split not in self._arrays:
            from deepfusenet.data.pipeline import load_pair_arrays

            self._arrays[split] = load_pair_arrays(
                self.dataset.splits[split], self.config.image_size
            )
        return self._arrays[split]

    def labels(self, split: str) -> np.ndarray:
        return np.array([pair.label for pair in self.dataset.splits[split]], dtype=np.int32)

    def epochs(self, stage: str) -> int:
        return int(self.config.epochs.get(stage, DEFAULT_EPOCHS[stage]))

    def record(self, name: str, probabilities: np.ndarray, labels: np.ndarray, history) -> dict:
        """Metrics on the test split + history + plots of one trained model; saved at once."""
        metrics = evaluate_probabilities(
            probabilities, labels, self.classes, self.vegetation_classes
        )
        metrics["weights"] = self.weights_label
        self.metrics[name] = metrics
        self.history[name] = history
        write_json(self.run.root / "metrics.json", self.metrics)
        write_json(self.run.root / "history.json", self.history)
        plot_training_curves(
            history, self.run.plots / f"{name}_training.png", self.plot_title(name)
        )
        plot_confusion(
            metrics["confusion_matrix"],
            self.classes,
            self.run.plots / f"{name}_confusion.png",
            self.plot_title(f"{name}: test accuracy {metrics['accuracy']:.3f}"),
        )
        probes = self.metrics.get("linear_probe")
        beside = stage_probe_text(probes, name) if probes else ""
        beside = f"; {beside}" if beside else ""
        self.log(
            f"  {name}: test accuracy {metrics['accuracy']:.3f}, vegetation TPR "
            f"{metrics['vegetation_tpr']:.3f}, FPR {metrics['vegetation_fpr']:.3f}{beside}"
        )
        return metrics

    def plot_title(self, title: str) -> str:
        """A plot's title with the run's weights (``... (weights: none (ImageNet unavailable))``)."""
        return f"{title} (weights: {self.weights_label})"

    def fit(self, build, name: str, epochs: int, callbacks=None, **fit_kwargs):
        kwargs = {"verbose": self.config.verbose, **fit_kwargs}
        return fit_resumable(
            build,
            folder=self.run.checkpoints,
            name=name,
            epochs=epochs,
            resume=self.config.resume,
            fit_kwargs=kwargs,
            callbacks=callbacks,
            log=self.log,
            seed=self.config.seed,
        )

    def fit_recipe(
        self,
        build_model: Callable[[], keras.Model],
        name: str,
        fit: FitRecipe,
        x,
        y: np.ndarray,
        validation: tuple | None,
        epochs: int | None = None,
    ) -> tuple[keras.Model, dict, dict]:
        """Fit ``build_model()`` as ``fit`` says: optimizer, schedule, label smoothing, best epoch.

        Parameters
        ----------
        build_model : returns the new, uncompiled model (called when there is nothing to resume)
        name : the checkpoint name
        fit : the recipe's fit
        x, y : training inputs and integer labels (N,)
        validation : ``(x, integer labels)`` of the validation split, or ``None``
        epochs : epochs of this fit (default ``fit.epochs``; the thesis slip sets 0)

        Returns
        -------
        model : trained; with ``fit.restore_best`` the best epoch's weights are restored
        history : per-epoch logs
        facts : ``{"epochs", "epochs_trained", "best_epoch", "best_val_accuracy"}`` (the last
            two when a best epoch was restored; ``best_epoch`` 0 = the starting weights)
        """
        epochs = fit.epochs if epochs is None else int(epochs)
        n_classes = len(self.classes)
        count = len(next(iter(x.values())) if isinstance(x, dict) else x)
        steps = max(1, math.ceil(count / fit.batch_size))
        targets = classifier_targets(y, n_classes, fit.label_smoothing)
        validation_data = None
        if validation is not None:
            validation_data = (
                validation[0],
                classifier_targets(validation[1], n_classes, fit.label_smoothing),
            )
        callbacks = []
        if fit.step_rate() is not None:
            callbacks.append(keras.callbacks.LearningRateScheduler(fit.step_rate()))
        if validation_data is not None and (fit.restore_best or fit.patience is not None):
            callbacks.append(
                BestEpoch(
                    self.run.checkpoints,
                    name,
                    patience=fit.patience,
                    validation=validation_data,
                    initial_candidate=fit.initial_candidate and fit.restore_best,
                    batch_size=fit.batch_size,
                )
            )
        model, history = self.fit(
            lambda: compile_classifier(
                build_model(), fit.make_optimizer(steps), fit.label_smoothing
            ),
            name,
            epochs,
            callbacks=callbacks or None,
            x=x,
            y=targets,
            batch_size=fit.batch_size,
            shuffle=True,
            validation_data=validation_data,
        )
        facts = {"epochs": epochs, "epochs_trained": len(history.get("loss", []))}
        if fit.restore_best and validation_data is not None:
            best = restore_best(model, self.run.checkpoints, name)
            if best is not None:
                facts.update(best_epoch=int(best["epoch"]), best_val_accuracy=best["val_accuracy"])
                self.log(
                    f"  {name}: best epoch {best['epoch']} of {facts['epochs_trained']} "
                    f"(val accuracy {best['val_accuracy']:.3f}) restored"
                )
        return model, history, facts

    def note_fit(self, name: str, facts: dict) -> None:
        """Add a fit's facts (:meth:`fit_recipe`) to ``metrics.json[name]["fit"]``."""
        self.metrics.setdefault(name, {})["fit"] = facts
        write_json(self.run.root / "metrics.json", self.metrics)

    def validation(self, inputs: Callable[[str], object]):
        return (inputs("val"), self.labels("val")) if "val" in self.split_names() else None

    def require(self, stage: str, files: list[str]) -> None:
        missing = [name for name in files if not (self.run.root / name).is_file()]
        if missing:
            raise RunError(
                f"stage {stage!r} needs {missing} in {self.run.root}; run the earlier stages "
                f"first (--stages {' '.join(STAGES[: STAGES.index(stage) + 1])})"
            )

    def frozen_base_features(self, stream: str, base: keras.Model) -> dict[str, np.ndarray]:
        """The frozen conv base's features of every split (``{split: (N, h, w, c)}``), cached.

        The bottleneck stage's top models and the linear probe are both trained on them.
        """
        index = STREAMS.index(stream)
        extractor = build_feature_extractor(base, stream, self.recipe.input_scaling)
        cache = self.cache(
            "bottleneck",
            stream=stream,
            layer=str(base.output.shape[1:]),
            base_weights=model_weights_digest(base),
            **self.scaling_key(),
        )
        features = {}
        for split in self.split_names():
            features[split], hit = cache.get_or_compute(
                split,
                lambda split=split, extractor=extractor, index=index: compute_features(
                    extractor, self.arrays(split)[index], self.batch_size
                ),
            )
            self.log(
                f"  bottleneck {stream}/{split}: features {features[split].shape} "
                f"({'cached' if hit else 'computed'})"
            )
        return features

    def linear_probe(self) -> None:
        """The run's baseline (:mod:`deepfusenet.training.linear_probe`) -> ``metrics.json``.

        Run before the stages, so that each stage's console line shows its probe beside it and
        the bottleneck heads can start as it (``recipe.init_from_probe``); the random seeds are
        set again afterwards, so the stages start as they would without it. The fitted
        coefficients go to ``RUN/linear_probe.npz`` before ``metrics.json`` records the probe,
        so a run whose metrics hold the probe also holds its coefficients.
        """
        started = time.perf_counter()
        features = {s: self.frozen_base_features(s, self.conv_base(s)) for s in STREAMS}
        labels = {split: self.labels(split) for split in self.split_names()}
        probes = linear_probes(
            features, labels, self.classes, self.vegetation_classes, seed=self.config.seed
        )
        weights = probe_coefficients(
            features, labels["train"], probes, STREAMS, len(self.classes), seed=self.config.seed
        )
        save_probe_weights(self.run.root / PROBE_WEIGHTS_FILE, weights)
        self._probe_weights = weights
        probes["weights"] = self.weights_label
        self.metrics["linear_probe"] = probes
        write_json(self.run.root / "metrics.json", self.metrics)
        # its time goes to timing.json only: metrics.json is equal between equal runs
        seconds = time.perf_counter() - started
        self.run.update_json("timing.json", {"linear_probe": seconds})
        for line in summary_lines(self.metrics)[: len(STREAMS) + 1]:
            self.log(line)
        self.log(f"linear probe: finished in {seconds:.1f} s")
        keras.utils.set_random_seed(int(self.config.seed))

    # ----------------------------------------------------------------------------- stages
    def bottleneck_stage(self) -> None:
        """A.11: cached conv-base features per split, a top model per stream.

        A recipe fit with ``weight_decay_candidates`` trains one head per weight decay and keeps
        the one scoring best on the validation split (:meth:`fit_choosing_weight_decay`).
        """
        candidate_names = []
        for stream in STREAMS:
            base = self.conv_base(stream)
            features = self.frozen_base_features(stream, base)
            name = f"bottleneck_{stream}"
            shape = features["train"].shape[1:]
            model, history, facts, names = self.fit_choosing_weight_decay(
                lambda shape=shape, stream=stream, features=features: self.top_model(
                    shape, stream, features["train"]
                ),
                name,
                self.recipe.bottleneck,
                x=features["train"],
                y=self.labels("train"),
                validation=self.validation(lambda split, features=features: features[split]),
                epochs=stream_epochs(self.recipe, "bottleneck", stream),
            )
            candidate_names += names
            save_model(model, self.run.model_path(name))
            probabilities = model.predict(features["test"], verbose=0)
            self.record(name, probabilities, self.labels("test"), history)
            self.note_fit(name, facts)
        # kept until both streams are done, so that a resumed stage reuses finished candidates
        self.run.remove_checkpoints(candidate_names)

    def fit_choosing_weight_decay(
        self,
        build_model: Callable[[], keras.Model],
        name: str,
        fit: FitRecipe,
        x,
        y: np.ndarray,
        validation: tuple | None,
        epochs: int | None = None,
    ) -> tuple[keras.Model, dict, dict, list[str]]:
        """:meth:`fit_recipe` once per weight decay of ``fit``; the best on validation is kept.

        With one weight decay (``fit.weight_decay_candidates`` empty), or without a validation
        split or best epoch to choose on (then ``fit.weight_decay`` alone, said in the log), this
        is :meth:`fit_recipe` under ``name``. Otherwise candidate ``i`` is fitted under ``<name>_wd<i>`` and scored by its
        restored best epoch: validation accuracy, ties broken by the lower validation loss, then
        by the earlier candidate. The test split plays no part in the choice.

        Returns
        -------
        model, history, facts : those of the chosen candidate; ``facts`` also holds
            ``weight_decay`` (the chosen one) and ``weight_decay_candidates``: one
            ``{"weight_decay", "best_epoch", "val_accuracy", "val_loss"}`` per candidate
        names : the candidates' checkpoint names (to remove once the stage is done)
        """
        decays = fit.weight_decays()
        if len(decays) > 1 and (validation is None or not fit.restore_best):
            self.log(
                f"  {name}: no validation split (or best epoch) to choose a weight decay on; "
                f"using {fit.weight_decay:g}"
            )
            decays = (fit.weight_decay,)
        if len(decays) == 1:
            chosen = replace(fit, weight_decay=decays[0])
            return (*self.fit_recipe(build_model, name, chosen, x, y, validation, epochs), [])
        names = [f"{name}_wd{index}" for index in range(len(decays))]
        best, scores = None, []
        for candidate, decay in zip(names, decays, strict=True):
            model, history, facts = self.fit_recipe(
                build_model, candidate, replace(fit, weight_decay=decay), x, y, validation, epochs
            )
            record = read_json(best_record_path(self.run.checkpoints, candidate), None)
            if record is None:
                raise RunError(f"{candidate}: no best epoch recorded in {self.run.checkpoints}")
            scores.append(
                {"weight_decay": decay, "best_epoch": int(record["epoch"]),
                 "val_accuracy": float(record["val_accuracy"]),
                 "val_loss": float(record["val_loss"])}
            )  # fmt: skip
            score = (scores[-1]["val_accuracy"], -scores[-1]["val_loss"])
            if best is None or score > best[0]:
                best = (score, model, history, {**facts, "weight_decay": decay})
        _, model, history, facts = best
        facts["weight_decay_candidates"] = scores
        self.log(
            f"  {name}: weight decay {facts['weight_decay']:g} chosen on val ("
            + ", ".join(f"{s['weight_decay']:g}: {s['val_accuracy']:.3f}" for s in scores)
            + ")"
        )
        return model, history, facts, names

    def autoencoder_stage(self) -> None:
        """Section 3.3.4: a sparse autoencoder per stream, then SAFE-CNN on the two encoders."""
        encoders = {}
        config = self.config
        code_size = min(config.code_input_size, config.image_size - config.image_size % 4)
        for index, stream in enumerate(STREAMS):
            name = f"autoencoder_{stream}"
            train_images = self.arrays("train")[index]

            def build(stream=stream):
                return compile_autoencoder(
                    build_autoencoder(
                        config.image_size,
                        stream,
                        rho=config.sparsity_target,
                        beta=config.sparsity_weight,
                        code_input_size=code_size,
                    )
                )

            probe = build()
            target = reconstruction_target(probe, train_images, self.batch_size)
            validation = None
            if "val" in self.split_names():
                val_images = self.arrays("val")[index]
                validation = (
                    val_images,
                    reconstruction_target(probe, val_images, self.batch_size),
                )
            autoencoder, history = self.fit(
                build,
                name,
                self.epochs("autoencoder"),
                x=train_images,
                y=target,
                batch_size=self.batch_size,
                shuffle=True,
                validation_data=validation,
            )
            save_model(autoencoder, self.run.model_path(name))
            test_images = self.arrays("test")[index]
            reconstruction = autoencoder.predict(test_images, verbose=0)
            test_target = reconstruction_target(autoencoder, test_images, self.batch_size)
            encoder = encoder_from_autoencoder(autoencoder, stream)
            codes = encoder.predict(test_images, verbose=0)
            self.metrics[name] = {
                "reconstruction_mse": float(np.mean((reconstruction - test_target) ** 2)),
                "mean_code_activation": float(np.mean(codes)),
                "sparsity_target": config.sparsity_target,
                "sparsity_weight": config.sparsity_weight,
                "weights": self.weights_label,
            }
            self.history[name] = history
            plot_training_curves(
                history, self.run.plots / f"{name}_training.png", self.plot_title(name)
            )
            self.log(
                f"  {name}: test reconstruction MSE {self.metrics[name]['reconstruction_mse']:.4f}"
                f", mean code activation {self.metrics[name]['mean_code_activation']:.3f}"
            )
            encoders[stream] = encoder
        code_probe = self.safe_codes_probe(encoders)

        def inputs(split):
            visual, thermal, _ = self.arrays(split)
            return {"visual": visual, "thermal": thermal}

        recipe = self.recipe
        code_norm = recipe.feature_norm

        def build_safe():
            model = build_safe_cnn(
                encoders["visual"],
                encoders["thermal"],
                len(self.classes),
                code_norm=code_norm,
                probe_skip=recipe.init_from_probe,
            )
            if code_norm:
                set_code_norm(model, safe_codes(model, inputs("train"), self.batch_size))
            if recipe.init_from_probe:
                init_safe_cnn_from_probe(
                    model, code_probe.mean, code_probe.std, code_probe.coef, code_probe.intercept
                )
                self.log("  safe_cnn: started as the linear probe of its codes (concatenated)")
            return model

        safe_cnn, history, facts = self.fit_recipe(
            build_safe,
            "safe_cnn",
            recipe.safe_cnn,
            x=inputs("train"),
            y=self.labels("train"),
            validation=self.validation(inputs),
        )
        save_model(safe_cnn, self.run.model_path("safe_cnn"))
        probabilities = safe_cnn.predict(inputs("test"), verbose=0)
        self.record("safe_cnn", probabilities, self.labels("test"), history)
        self.note_fit("safe_cnn", facts)

    def safe_codes_probe(self, encoders: dict[str, keras.Model]) -> ProbeWeights:
        """SAFE-CNN's own baseline: the linear probes of the frozen encoders' pooled codes.

        Stored in ``metrics.json["linear_probe"]["safe_codes"]`` before SAFE-CNN trains, so that
        its console line shows them; recomputed from the encoders on a resumed stage (the same
        weights give the same codes, and the fit is deterministic), its time in ``timing.json``
        only. Returns the coefficients of the ``concatenated`` probe (SAFE-CNN's start with
        ``recipe.init_from_probe``).
        """
        started = time.perf_counter()
        codes = {
            stream: {
                split: encoder.predict(
                    self.arrays(split)[STREAMS.index(stream)],
                    batch_size=self.batch_size,
                    verbose=0,
                )
                for split in self.split_names()
            }
            for stream, encoder in encoders.items()
        }
        labels = {split: self.labels(split) for split in self.split_names()}
        probes = linear_probes(
            codes,
            labels,
            self.classes,
            self.vegetation_classes,
            seed=self.config.seed,
            features_note=SAFE_CODES_NOTE,
        )
        probes["weights"] = self.weights_label
        self.metrics.setdefault("linear_probe", {})[SAFE_CODES] = probes
        write_json(self.run.root / "metrics.json", self.metrics)
        weights = probe_coefficients(
            codes,
            labels["train"],
            probes,
            ["concatenated"],
            len(self.classes),
            seed=self.config.seed,
        )["concatenated"]
        seconds = time.perf_counter() - started
        self.run.update_json("timing.json", {f"linear_probe_{SAFE_CODES}": seconds})
        for probe in PROBES:
            self.log(f"  {probe_text(probes, probe, SAFE_CODES)}")
        return weights

    def top_model(self, shape: tuple, stream: str, train_features: np.ndarray) -> keras.Model:
        """A new bottleneck top model of the recipe's head (its norm set on ``train_features``),
        started as the stream's linear probe with ``recipe.init_from_probe``."""
        model = build_top_model(
            shape, len(self.classes), stream, self.recipe.head, self.recipe.feature_norm
        )
        if self.recipe.feature_norm:
            set_feature_norm(model, stream, train_features)
        if self.recipe.init_from_probe:
            probe = self.probe_weights()[stream]
            init_head_from_probe(model, stream, probe.mean, probe.std, probe.coef, probe.intercept)
            self.log(f"  bottleneck_{stream}: head started as the linear probe")
        return model

    def probe_weights(self) -> dict[str, ProbeWeights]:
        """The fitted probes' coefficients (``RUN/linear_probe.npz``, :meth:`linear_probe`)."""
        if self._probe_weights is None:
            try:
                self._probe_weights = load_probe_weights(self.run.root / PROBE_WEIGHTS_FILE)
            except ValueError as error:
                raise RunError(str(error)) from None
        return self._probe_weights

    def probe_needed(self) -> bool:
        """Whether :meth:`linear_probe` must run: not yet in metrics.json, or its coefficients
        missing (a run from before they were kept) while a bottleneck head is to start from them."""
        if not set(self.stages) & set(PATCH_STAGES):
            return False
        if "linear_probe" not in self.metrics:
            return True
        heads_to_train = (
            self.recipe.init_from_probe
            and "bottleneck" in self.stages
            and not (self.config.resume and self.run.stage_done("bottleneck"))
        )
        return heads_to_train and not (self.run.root / PROBE_WEIGHTS_FILE).is_file()

    def scaling_key(self) -> dict:
        """Cache-key field of the recipe's input scaling (none for caffe: the keys it always had)."""
        scaling = self.recipe.input_scaling
        return {} if scaling == "caffe" else {"input_scaling": scaling}

    def _stream_models(self):
        """Per stream: (stream model with frozen lower layers, prefix, last block)."""
        models = {}
        boundary = self.recipe.freeze_boundary
        for stream in STREAMS:
            base = self.conv_base(stream)
            freeze_lower_layers(base, self.backbone, boundary)
            prefix, last_block = split_at_freeze_boundary(base, self.backbone, boundary)
            stream_model = build_stream_model(
                base,
                stream,
                len(self.classes),
                self.recipe.head,
                self.recipe.input_scaling,
                self.recipe.feature_norm,
            )
            models[stream] = (stream_model, prefix, last_block)
        return models

    def boundary_features(self, prefixes: dict[str, keras.Model]) -> dict[str, dict]:
        """Freeze-boundary features: ``{split: {"visual", "thermal", "labels"}}``.

        ``train`` holds ``augmented_copies`` augmented passes over the training split (one paired
        pipeline pass per copy, both streams from the same augmented pair); ``val``/``test``
        are un-augmented. All of it is cached on disk.
        """
        from deepfusenet.data.pipeline import make_paired_dataset

        boundary = {s: prefixes[s].output.shape[1:] for s in STREAMS}
        raw_prefix = {}
        for s in STREAMS:
            raw = keras.Input(shape=prefixes[s].input.shape[1:], name=s)
            preprocessed = input_preprocess_layer(s, self.recipe.input_scaling)(raw)
            raw_prefix[s] = keras.Model(raw, prefixes[s](preprocessed), name=f"{s}_raw_prefix")
        inputs = {s: keras.Input(shape=prefixes[s].input.shape[1:], name=s) for s in STREAMS}
        paired = keras.Model(
            inputs, {s: raw_prefix[s](inputs[s]) for s in STREAMS}, name="paired_prefix"
        )
        prefix_weights = {s: model_weights_digest(prefixes[s]) for s in STREAMS}
        result: dict[str, dict] = {}
        copies = self.config.augmented_copies
        augmented = self.cache(
            "boundary_augmented",
            layer=str(boundary),
            prefix_weights=prefix_weights,
            copies=copies,
            augment_seed=self.config.seed,
            pipeline=_source_digest("deepfusenet.data.pipeline", "deepfusenet.data.augment"),
            **self.scaling_key(),
        )
        plain = self.cache(
            "boundary", layer=str(boundary), prefix_weights=prefix_weights, **self.scaling_key()
        )
        parts = []
        for copy in range(copies):
            names = [f"train_aug{copy}_{s}" for s in (*STREAMS, "labels")]
            loaded = [augmented.load(name) for name in names]
            if any(array is None for array in loaded):
                dataset = make_paired_dataset(
                    self.dataset.splits["train"],
                    self.config.image_size,
                    self.batch_size,
                    shuffle=False,
                    augment=True,
                    seed=self.config.seed * 1000 + copy,
                )
                chunks = {s: [] for s in (*STREAMS, "labels")}
                for batch, labels in dataset:
                    outputs = paired.predict_on_batch(batch)
                    for s in STREAMS:
                        chunks[s].append(np.asarray(outputs[s], dtype=np.float32))
                    chunks["labels"].append(np.asarray(labels, dtype=np.int32))
                loaded = [np.concatenate(chunks[s]) for s in (*STREAMS, "labels")]
                for name, array in zip(names, loaded, strict=True):
                    augmented.save(name, array)
                self.log(f"  finetune: augmented copy {copy + 1}/{copies} computed")
            parts.append(loaded)
        result["train"] = {
            key: np.concatenate([part[i] for part in parts])
            for i, key in enumerate((*STREAMS, "labels"))
        }
        for split in self.split_names():
            if split == "train":
                continue
            result[split] = {"labels": self.labels(split)}
            for index, stream in enumerate(STREAMS):
                result[split][stream], _ = plain.get_or_compute(
                    f"{split}_{stream}",
                    lambda split=split, index=index, stream=stream: compute_features(
                        raw_prefix[stream],
                        self.arrays(split)[index],
                        self.batch_size,
                    ),
                )
        return result

    def finetune_stage(self) -> None:
        """A.13: per stream, head from the bottleneck stage, last block trained on cached features."""
        self.require("finetune", [f"bottleneck_{s}.keras" for s in STREAMS])
        models = self._stream_models()
        features = self.boundary_features({s: models[s][1] for s in STREAMS})
        for stream in STREAMS:
            stream_model, _, last_block = models[stream]
            name = f"finetune_{stream}"
            top = load_model(self.run.model_path(f"bottleneck_{stream}"), compile=False)
            copy_head_weights(top, stream_model, stream)
            trainer, history, facts = self.fit_recipe(
                lambda stream=stream, stream_model=stream_model, last_block=last_block: (
                    build_trainer(last_block, stream_model, stream)
                ),
                name,
                self.recipe.finetune,
                x=features["train"][stream],
                y=features["train"]["labels"],
                validation=(
                    (features["val"][stream], features["val"]["labels"])
                    if "val" in features
                    else None
                ),
                epochs=stream_epochs(self.recipe, "finetune", stream),
            )
            copy_trainer_weights(trainer, stream_model, stream)
            save_model(stream_model, self.run.model_path(name))
            index = STREAMS.index(stream)
            probabilities = stream_model.predict(
                self.arrays("test")[index], batch_size=self.batch_size, verbose=0
            )
            self.record(name, probabilities, self.labels("test"), history)
            self.note_fit(name, facts)

    def fuse_stage(self) -> None:
        """A.14: the fine-tuned streams merged -> deepfusenet.keras.

        The recipe's ``fuse`` fit trains the fusion head on the frozen streams' embeddings (or
        softmax outputs); its ``fuse_joint`` fit, when ``fuse_last_block``, then trains the head
        together with each stream's trainable block and head on the cached boundary features.
        """
        self.require("fuse", [f"finetune_{s}.keras" for s in STREAMS])
        recipe = self.recipe
        level = recipe.fusion_level
        n_classes = len(self.classes)
        stream_models, prefixes, blocks, embedders, base_names = {}, {}, {}, {}, {}
        for stream in STREAMS:
            stream_model = load_model(self.run.model_path(f"finetune_{stream}"), compile=False)
            base = next(layer for layer in stream_model.layers if isinstance(layer, keras.Model))
            prefixes[stream], blocks[stream] = split_at_freeze_boundary(
                base, self.backbone, recipe.freeze_boundary
            )
            embedders[stream] = boundary_embedding(blocks[stream], stream_model, stream, level)
            stream_models[stream] = stream_model
            base_names[stream] = base.name
        features = self.boundary_features(prefixes)
        suffix = "probabilities" if level == "probabilities" else "embedding"

        def new_head():
            if level == "probabilities":
                return build_probability_fusion_head(n_classes)
            head = build_fusion_head(n_classes)
            if recipe.fusion_init == "streams":
                init_fusion_from_streams(head, stream_models)
            return head

        head, history, facts = None, {}, {}
        if recipe.fuse is not None:

            def embed(split):
                return {
                    f"{s}_{suffix}": np.asarray(
                        embedders[s].predict(features[split][s], batch_size=64, verbose=0),
                        dtype=np.float32,
                    )
                    for s in STREAMS
                }

            embedded = {split: embed(split) for split in features}
            head, history, facts = self.fit_recipe(
                new_head,
                FUSION_HEAD,
                recipe.fuse,
                x=embedded["train"],
                y=features["train"]["labels"],
                validation=(
                    (embedded["val"], features["val"]["labels"]) if "val" in embedded else None
                ),
            )
        if recipe.fuse_last_block and recipe.fuse_joint is not None:
            first_head = head if head is not None else new_head()

            def joint_inputs(split):
                return {f"{s}_boundary_features": features[split][s] for s in STREAMS}

            joint, joint_history, joint_facts = self.fit_recipe(
                lambda: build_joint_trainer(blocks, stream_models, first_head),
                JOINT_TRAINER,
                recipe.fuse_joint,
                x=joint_inputs("train"),
                y=features["train"]["labels"],
                validation=(
                    (joint_inputs("val"), features["val"]["labels"]) if "val" in features else None
                ),
            )
            head = copy_joint_weights(joint, stream_models, base_names)
            if history:  # the head's fit is deepfusenet's history, the joint fit its own
                self.history[f"deepfusenet_{JOINT_TRAINER}"] = joint_history
            else:
                history = joint_history
            facts = {"head": facts, "joint": joint_facts} if facts else {"joint": joint_facts}
        elif head is None:
            raise RunError(
                f"--recipe {recipe.name}: the fusion stage trains nothing (no head fit and "
                "--fuse-last-block off); pass --fuse-last-block"
            )
        model = build_deepfusenet(stream_models["visual"], stream_models["thermal"], head)
        save_model(model, self.run.model_path("deepfusenet"))
        visual, thermal, _ = self.arrays("test")
        probabilities = model.predict(
            {"visual": visual, "thermal": thermal}, batch_size=self.batch_size, verbose=0
        )
        self.record("deepfusenet", probabilities, self.labels("test"), history)
        self.note_fit("deepfusenet", facts)

    def segment_stage(self) -> None:
        """The dense segmenter on the scenes (:func:`~deepfusenet.training.segment_stage.train_segmenter`).

        ``segmenter.keras``, its curves and overlays in ``plots/``; ``metrics.json["segmenter"]``:
        pooled test counts and TPR/FPR/precision/IoU/F1/FP-TP at the threshold chosen on val,
        per-frame metrics and the stage's seconds; ``history.json["segmenter"]``; the threshold,
        crop, modality dropout, precision, scenes and split in ``run.json``.
        """
        from deepfusenet.training.segment_stage import SegmentConfig, train_segmenter

        config = self.config
        names = self.segment_names
        spec = ",".join(f"{split}:" + ",".join(names[split]) for split in names)
        result = train_segmenter(
            SegmentConfig(
                scenes=Path(config.segment_scenes),
                out=self.run.root,
                split=spec,
                arch=config.segmenter_arch,
                weights=self.weights,
                encoder_blocks=config.encoder_blocks,
                freeze_blocks=config.freeze_blocks,
                crop=config.crop,
                batch_size=config.segment_batch_size,
                epochs=self.epochs("segment"),
                steps_per_epoch=config.segment_steps,
                modality_dropout=config.modality_dropout,
                precision=self.segment_precision,
                resume=config.resume,
                seed=config.seed,
                registration=None if config.registration is None else Path(config.registration),
            ),
            log=self.log,
        )
        threshold = result["threshold"]
        self.metrics["segmenter"] = {
            **result["test"],
            "threshold": threshold["threshold"],
            "val_iou": threshold["iou"],
            "test_frames": len(result["test_per_image"]),
            "per_image": result["test_per_image"],
            "seconds": result["timings"],
            "segmenter_arch": config.segmenter_arch,
            "weights": self.weights_label
            if config.segmenter_arch == "vgg16"
            else "none (compact: trained from scratch)",
        }
        self.history["segmenter"] = result["history"]
        write_json(self.run.root / "metrics.json", self.metrics)
        write_json(self.run.root / "history.json", self.history)
        self.segment_facts = {
            "segment_threshold": float(threshold["threshold"]),
            "segment_arch": config.segmenter_arch,
            "segment_crop": int(config.crop),
            "segment_modality_dropout": float(config.modality_dropout),
            "segment_precision": self.segment_precision,
            "segment_precision_requested": config.segment_precision,
            "segment_scenes": str(Path(config.segment_scenes).resolve()),
            "segment_split": names,
            "registration": None
            if config.registration is None
            else json.loads(Path(config.registration).read_text(encoding="utf-8")),
        }
        self.run_info().write(self.run.root / RUN_FILE)

    # ----------------------------------------------------------------------------- driver
    def run_all(self) -> dict:
        """Run the requested stages in order; returns the metrics of the run."""
        strategy = make_strategy(self.config.strategy)
        methods = {
            "bottleneck": self.bottleneck_stage,
            "autoencoder": self.autoencoder_stage,
            "finetune": self.finetune_stage,
            "fuse": self.fuse_stage,
            "segment": self.segment_stage,
        }
        if self.probe_needed():
            self.log("linear probe: started")
            with strategy.scope():
                self.linear_probe()
        for stage in self.stages:
            if self.config.resume and self.run.stage_done(stage):
                self.log(f"stage {stage}: already finished in {self.run.root}, skipped")
                continue
            if stage in self.config.restart_stages:
                self.run.remove_checkpoints(STAGE_MODELS[stage])
                self.log(f"stage {stage}: checkpoints dropped, restarted from epoch 0")
            started = time.perf_counter()
            self.log(f"stage {stage}: started")
            try:
                with strategy.scope():
                    methods[stage]()
            except CheckpointMissingError as error:
                raise RunError(
                    f"stage {stage}: {error}; restore the file, or restart the stage from epoch "
                    f"0 deliberately with --restart-stage {stage} (its finished epochs are lost)"
                ) from None
            self.run.mark_stage_done(stage)
            self.run.remove_checkpoints(STAGE_MODELS[stage])
            for name in STAGE_LEFTOVERS.get(stage, []):
                (self.run.root / name).unlink(missing_ok=True)
            timing = self.run.update_json("timing.json", {stage: time.perf_counter() - started})
            self.log(f"stage {stage}: finished in {timing[stage]:.1f} s")
        return self.metrics


def run_training(config: TrainConfig, log: Callable[[str], None] = _log) -> dict:
    """Configure precision and seeds, then train every requested stage (see module docstring).

    Returns
    -------
    The run's metrics (what ``RUN/metrics.json`` holds).

    Raises
    ------
    RunError, ValueError
        Unusable settings or data (messages name the option or file).
    deepfusenet.models.backbone.WeightsUnavailableError
        ``--weights imagenet`` when the weights cannot be downloaded.
    """
    configure_precision(config.precision)
    configure_determinism(config.seed, config.deterministic)
    if (
        (config.batch_size is not None and config.batch_size <= 0)
        or config.image_size <= 0
        or config.augmented_copies <= 0
    ):
        raise RunError(
            f"--batch-size {config.batch_size}, --image-size {config.image_size} and "
            f"--augmented-copies {config.augmented_copies} must be positive"
        )
    for stage, value in config.epochs.items():
        if int(value) < 0 or not math.isfinite(value):
            raise RunError(f"epochs of {stage}: {value}; expected a non-negative integer")
    training = Training(config, log=log)
    configure_precision(training.precision)  # a resumed run's recorded precision (auto)
    training.prepare_folder()
    started = time.perf_counter()
    log(weights_banner(training.weights_choice))
    log(
        f"run {training.run.root}: {len(training.classes)} classes {training.classes}, "
        f"pairs per split {training.dataset.counts()}, "
        f"backbone {training.backbone}, weights {training.weights_label}, {config.image_size} "
        f"px, {training.precision} (--precision {config.precision}), recipe "
        f"{training.recipe.name}, pid {os.getpid()}, python {sys.version.split()[0]}"
    )
    log(precision_line(training))
    metrics = training.run_all()
    for line in summary_lines(metrics):
        log(line)
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    training.run.update_json(
        "timing.json",
        {"total_seconds": time.perf_counter() - started, "peak_rss_mb": peak_rss_mb},
    )
    log(f"peak resident memory {peak_rss_mb:.0f} MB")
    log(weights_banner(training.weights_choice))
    return metrics


def precision_line(training: Training) -> str:
    """The console line saying which precision each part trains in on this CPU, and why."""
    cpu = read_cpu()
    why = (
        "bf16 is native here (amx_bf16)"
        if cpu.native_bf16
        else "no AMX (amx_bf16) here, so auto means fp32: emulated bf16 trained 0.09x as fast on "
        "an AVX2 CPU"
    )
    parts = [f"patch stages {training.precision} (--precision {training.config.precision})"]
    if "segment" in training.stages:
        parts.append(
            f"segment {training.segment_precision} "
            f"(--segment-precision {training.config.segment_precision})"
        )
    return f"cpu: {cpu.line()}; {', '.join(parts)}; {why}"


def weights_banner(choice: WeightsChoice) -> str:
    """The one prominent console line naming the run's weights (printed at start and at end)."""
    text = f"===== weights: {choice.label} ====="
    if choice.requested == AUTO and choice.resolved == "none":
        text += (
            " the conv bases start from random initialisation, so accuracy is far below an "
            "ImageNet run; put the Keras ImageNet file into ~/.keras/models/ or pass "
            "--weights PATH"
        )
    return text
