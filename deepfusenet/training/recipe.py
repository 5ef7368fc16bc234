"""Training recipes (``--recipe``): what each patch stage trains with, in one table.

Three recipes, chosen by name:

- ``kit`` (train.py's default, the recommended one): for a few hundred pairs. Globally average
  pooled heads on standardised features that start as the run's linear probe (LP-FT) and keep
  that start as a candidate for the best epoch, AdamW with weight decay, label smoothing, the best epoch by validation accuracy
  restored at the end of every fit (ties broken by the lower validation loss), early stopping,
  fine-tuning with a linear warm-up and a low learning rate whose first candidate is the trained
  head itself (so it never ends below the bottleneck head on the validation split), and fusion of
  the fine-tuned streams' embeddings followed by a joint pass that also trains their block 5.
- ``thesis``: the dissertation's listings as written (A.11 ``veg_bottleneck.py``, A.13
  ``veg_finetune.py``, A.14 ``DeepFuseNet_plants18.py``): SGD everywhere (A.11: lr 1e-5, decay
  1e-6, momentum 0.95, Nesterov, 50 epochs, batch 16; A.13: ``layers[:16]`` frozen, lr 5e-4,
  momentum 0.5, 30 epochs, batch 32; A.14: the two streams' *softmax outputs* concatenated ->
  Dense(K) relu -> Dense(K) softmax with block 5 and the heads still trainable, lr 1e-6, momentum
  0.7, batch 64, 1 epoch), inputs scaled by 1/255. ``thesis_slips`` also reproduces A.14's
  ``initial_epoch == epochs`` slip: the infrared stream's head trains 1 epoch and is never
  fine-tuned.
- ``legacy``: what train.py did before recipes existed (RMSprop 1e-4 top models, 10 epochs;
  fine-tuning from ``block4_pool`` with SGD 5e-4 then 5e-5, momentum 0.5, 4 epochs; a feature
  fusion head with Adam 1e-3 over frozen streams, 10 epochs; caffe inputs; batch 16).

A :class:`Recipe` is plain data; :func:`resolve_recipe` applies the command line's explicit
options over it and records which source set each value (``run.json["recipe"]``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import keras

RECIPES = ("kit", "thesis", "legacy")
HEADS = ("flatten", "gap")
INPUT_SCALINGS = ("caffe", "unit")
FUSION_LEVELS = ("features", "probabilities")
OPTIMIZERS = ("sgd", "rmsprop", "adam", "adamw")
#: A.13 ``for layer in model.layers[:16]: layer.trainable = False`` on VGG16: the input layer
#: and 15 layers, i.e. everything up to and including ``block5_conv1``.
THESIS_FREEZE_BOUNDARY = "block5_conv1"


@dataclass(frozen=True)
class FitRecipe:
    """How one model is fitted.

    Attributes
    ----------
    optimizer : one of :data:`OPTIMIZERS`
    learning_rate : peak learning rate
    epochs : epochs of the fit (the ``--<stage>-epochs`` options override it)
    batch_size : examples per step (``--batch-size`` overrides it)
    momentum, nesterov : SGD's
    decay : Keras 1/2 ``decay``: ``lr / (1 + decay * step)`` (A.11's 1e-6)
    weight_decay : decoupled weight decay of the optimizer (0 = none)
    weight_decay_candidates : when given, the fit is run once per weight decay listed and the
        one whose restored best epoch scores best on the validation split (accuracy, ties: the
        lower validation loss, then the earlier candidate) is kept; ``weight_decay`` is then
        unused. Keras' decoupled decay shrinks the weights by ``learning_rate * weight_decay``
        per step, so 1e-4 at lr 1e-3 is next to no decay: the grid spans orders of magnitude.
        Chosen on validation only (never the test split); ``()`` = ``weight_decay`` alone.
    label_smoothing : of the cross-entropy (0 = integer labels, the sparse loss)
    warmup_epochs : linear warm-up from 0 to ``learning_rate``, then cosine decay to 0 (0 = a
        constant rate, or ``step_schedule``)
    step_schedule : the legacy fine-tuning schedule (the rate divided by 10 after half the epochs)
    patience : early stopping after this many epochs without a better validation score
        (``None``: never)
    restore_best : restore the epoch with the best validation score at the end of the fit
    initial_candidate : with ``restore_best``, the weights the fit starts from compete too
        ("epoch 0"), so a fit never ends below its starting point on the validation split
    """

    optimizer: str
    learning_rate: float
    epochs: int
    batch_size: int
    momentum: float = 0.0
    nesterov: bool = False
    decay: float = 0.0
    weight_decay: float = 0.0
    weight_decay_candidates: tuple[float, ...] = ()
    label_smoothing: float = 0.0
    warmup_epochs: int = 0
    step_schedule: bool = False
    patience: int | None = None
    restore_best: bool = False
    initial_candidate: bool = False

    def weight_decays(self) -> tuple[float, ...]:
        """The weight decays this fit tries: its candidates, or ``(weight_decay,)``."""
        return tuple(self.weight_decay_candidates) or (self.weight_decay,)

    def make_optimizer(self, steps_per_epoch: int) -> keras.optimizers.Optimizer:
        """A new Keras optimizer for this fit (``steps_per_epoch`` sizes the schedules)."""
        rate: float | keras.optimizers.schedules.LearningRateSchedule = self.learning_rate
        if self.warmup_epochs > 0:
            warmup = max(1, self.warmup_epochs * steps_per_epoch)
            rate = keras.optimizers.schedules.CosineDecay(
                0.0,
                decay_steps=max(1, self.epochs * steps_per_epoch - warmup),
                warmup_target=self.learning_rate,
                warmup_steps=warmup,
            )
        elif self.decay > 0:
            rate = keras.optimizers.schedules.InverseTimeDecay(
                self.learning_rate, decay_steps=1, decay_rate=self.decay
            )
        # Keras 3 applies ``weight_decay`` decoupled, in every optimizer (None: none)
        decay = self.weight_decay or None
        if self.optimizer == "sgd":
            return keras.optimizers.SGD(
                rate, momentum=self.momentum, nesterov=self.nesterov, weight_decay=decay
            )
        if self.optimizer == "rmsprop":
            return keras.optimizers.RMSprop(rate, weight_decay=decay)
        if self.optimizer == "adam":
            return keras.optimizers.Adam(rate, weight_decay=decay)
        return keras.optimizers.AdamW(rate, weight_decay=self.weight_decay)

    def step_rate(self):
        """The legacy step schedule (epoch -> rate) or ``None`` when not used."""
        if not self.step_schedule:
            return None
        switch = math.ceil(self.epochs / 2)
        high, low = self.learning_rate, self.learning_rate / 10

        def schedule(epoch: int, _current=None) -> float:
            return high if epoch < switch else low

        return schedule


@dataclass(frozen=True)
class Recipe:
    """Every setting of the patch stages (bottleneck, finetune, fuse; SAFE-CNN) of one recipe.

    Attributes
    ----------
    name : one of :data:`RECIPES`
    input_scaling : ``caffe`` (BGR minus the ImageNet mean) or ``unit`` (pixels / 255, A.11-A.14)
    head : ``flatten`` (A.11's Flatten -> Dense 256) or ``gap`` (global average pooling -> Dense)
    feature_norm : the heads standardise each conv-feature channel with the training features'
        statistics, frozen (:class:`deepfusenet.models.bottleneck.Head`)
    freeze_boundary : the last frozen conv-base layer while fine-tuning (``None``: the backbone's
        own boundary, ``block4_pool`` for VGG16)
    fusion_level : ``features`` (the streams' 256-unit embeddings -> Dense 256 -> Dropout ->
        softmax) or ``probabilities`` (A.14: the softmax outputs -> Dense(K) relu -> softmax)
    fusion_init : ``streams``: the ``features`` fusion head starts as the product of the two
        streams' softmax outputs (:func:`deepfusenet.models.fusion.init_fusion_from_streams`);
        ``random``: Keras' initialisation
    fuse_last_block : the fusion stage also trains each stream's trainable block and head jointly
        (``fuse_joint``)
    thesis_slips : reproduce A.14's slip (the infrared stream trains ~1 epoch)
    init_from_probe : the bottleneck heads start as the run's linear probe of their stream
        (:func:`deepfusenet.models.probe_head.init_head_from_probe`; linear probing, then
        fine-tuning), and SAFE-CNN, given a pooled skip of its codes, as the probe of its
        concatenated codes (:func:`deepfusenet.models.autoencoder.init_safe_cnn_from_probe`); in
        ``kit`` that start also competes as epoch 0 for the best epoch
        (``bottleneck.initial_candidate``, ``safe_cnn.initial_candidate``), so a restored head
        or SAFE-CNN is never below its probe on val. ``False``: Keras' random initialisation
        (and SAFE-CNN without the skip)
    bottleneck, finetune, fuse : the fits of the stages; ``fuse`` fits the fusion head on frozen
        embeddings (``None`` when the recipe fuses jointly only, as A.14)
    fuse_joint : the joint fit of fusion head + trainable blocks (``None``: none)
    safe_cnn : the fit of SAFE-CNN on the frozen sparse encoders (autoencoder stage); with
        ``feature_norm`` its codes are standardised too. The thesis gives no SAFE-CNN training
        settings (no listing), so ``thesis`` and ``legacy`` keep what the kit used before recipes
    """

    name: str
    input_scaling: str
    head: str
    feature_norm: bool
    freeze_boundary: str | None
    fusion_level: str
    fusion_init: str
    fuse_last_block: bool
    bottleneck: FitRecipe
    finetune: FitRecipe
    fuse: FitRecipe | None
    fuse_joint: FitRecipe | None
    safe_cnn: FitRecipe
    thesis_slips: bool = False
    init_from_probe: bool = False
    sources: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The recipe as JSON data (``run.json["recipe"]``)."""
        return asdict(self)


KIT = Recipe(
    name="kit",
    input_scaling="caffe",
    head="gap",
    feature_norm=True,
    freeze_boundary=None,
    fusion_level="features",
    fusion_init="streams",
    fuse_last_block=True,
    bottleneck=FitRecipe(
        "adamw", 1e-3, epochs=40, batch_size=16, weight_decay=1e-4, label_smoothing=0.1,
        patience=10, restore_best=True, initial_candidate=True,
    ),
    finetune=FitRecipe(
        "adamw", 1e-5, epochs=12, batch_size=16, weight_decay=1e-4, label_smoothing=0.1,
        warmup_epochs=2, patience=5, restore_best=True, initial_candidate=True,
    ),
    fuse=FitRecipe(
        "adamw", 1e-4, epochs=30, batch_size=16, weight_decay=1e-4, label_smoothing=0.1,
        patience=8, restore_best=True, initial_candidate=True,
    ),
    fuse_joint=FitRecipe(
        "adamw", 5e-6, epochs=4, batch_size=16, weight_decay=1e-4, label_smoothing=0.1,
        warmup_epochs=1, patience=3, restore_best=True, initial_candidate=True,
    ),
    safe_cnn=FitRecipe(
        "adamw", 1e-3, epochs=40, batch_size=16, weight_decay=1e-4, label_smoothing=0.1,
        patience=10, restore_best=True, initial_candidate=True,
    ),
    init_from_probe=True,
)  # fmt: skip
#: SAFE-CNN's fit before recipes (Adam 1e-3, 20 epochs): no listing gives the thesis's
PRE_RECIPE_SAFE_CNN = FitRecipe("adam", 1e-3, epochs=20, batch_size=16)
THESIS = Recipe(
    name="thesis",
    input_scaling="unit",
    head="flatten",
    feature_norm=False,
    freeze_boundary=THESIS_FREEZE_BOUNDARY,
    fusion_level="probabilities",
    fusion_init="random",
    fuse_last_block=True,
    bottleneck=FitRecipe(
        "sgd", 1e-5, epochs=50, batch_size=16, momentum=0.95, nesterov=True, decay=1e-6
    ),
    finetune=FitRecipe("sgd", 5e-4, epochs=30, batch_size=32, momentum=0.5),
    fuse=None,
    fuse_joint=FitRecipe("sgd", 1e-6, epochs=1, batch_size=64, momentum=0.7),
    safe_cnn=PRE_RECIPE_SAFE_CNN,
)
LEGACY = Recipe(
    name="legacy",
    input_scaling="caffe",
    head="flatten",
    feature_norm=False,
    freeze_boundary=None,
    fusion_level="features",
    fusion_init="random",
    fuse_last_block=False,
    bottleneck=FitRecipe("rmsprop", 1e-4, epochs=10, batch_size=16),
    finetune=FitRecipe("sgd", 5e-4, epochs=4, batch_size=16, momentum=0.5, step_schedule=True),
    fuse=FitRecipe("adam", 1e-3, epochs=10, batch_size=16),
    fuse_joint=None,
    safe_cnn=PRE_RECIPE_SAFE_CNN,
)
BUILT_IN = {"kit": KIT, "thesis": THESIS, "legacy": LEGACY}
#: recipe fits per ``--<stage>-epochs`` option (``fuse`` sets both fusion fits)
EPOCH_FITS = {"bottleneck": ("bottleneck",), "finetune": ("finetune",),
              "fuse": ("fuse", "fuse_joint"), "safe_cnn": ("safe_cnn",)}  # fmt: skip
#: thesis_slips: A.14's infrared stream, head trained 1 epoch (``epochs=1``), the later fits
#: run from ``initial_epoch`` equal to ``epochs`` and train nothing
SLIP_EPOCHS = {"bottleneck": 1, "finetune": 0}


@dataclass(frozen=True)
class RecipeOptions:
    """Options of the command line that override a recipe's values (``None``: not given)."""

    epochs: dict[str, int] = field(default_factory=dict)
    batch_size: int | None = None
    head: str | None = None
    weight_decay: float | None = None
    bottleneck_weight_decays: tuple[float, ...] | None = None
    label_smoothing: float | None = None
    patience: int | None = None
    fuse_last_block: bool | None = None
    thesis_slips: bool = False
    init_from_probe: bool | None = None


def resolve_recipe(name: str, options: RecipeOptions | None = None) -> Recipe:
    """The recipe ``name`` with the explicit ``options`` applied; ``sources`` says who set what.

    Parameters
    ----------
    name : one of :data:`RECIPES`
    options : explicit command-line values (each overrides the recipe's value for every fit it
        concerns, e.g. ``--batch-size`` every fit's batch size)

    Returns
    -------
    Recipe whose ``sources`` maps each overridden setting to the option that set it; settings not
    listed come from the recipe.

    Raises
    ------
    ValueError
        Unknown recipe or head, a negative value (or no value in ``bottleneck_weight_decays``),
        or ``thesis_slips`` with another recipe.

    Examples
    --------
    >>> recipe = resolve_recipe("thesis", RecipeOptions(batch_size=8))
    >>> recipe.finetune.batch_size, recipe.sources["batch_size"]
    (8, '--batch-size')
    """
    if name not in BUILT_IN:
        raise ValueError(f"--recipe {name!r}: expected one of {RECIPES}")
    options = options or RecipeOptions()
    recipe = BUILT_IN[name]
    sources: dict[str, str] = {}
    if options.thesis_slips and name != "thesis":
        raise ValueError(
            f"--thesis-slips reproduces slips of the thesis listings; use it with --recipe "
            f"thesis, not {name!r}"
        )
    if options.head is not None:
        if options.head not in HEADS:
            raise ValueError(f"--head {options.head!r}: expected one of {HEADS}")
        recipe = replace(recipe, head=options.head)
        sources["head"] = "--head"
    if options.fuse_last_block is not None:
        recipe = replace(recipe, fuse_last_block=options.fuse_last_block)
        sources["fuse_last_block"] = "--fuse-last-block"
    if options.init_from_probe is not None:
        # the probe start and its place among the best-epoch candidates come and go together
        recipe = replace(
            recipe,
            init_from_probe=options.init_from_probe,
            bottleneck=replace(recipe.bottleneck, initial_candidate=options.init_from_probe),
            safe_cnn=replace(recipe.safe_cnn, initial_candidate=options.init_from_probe),
        )
        sources["init_from_probe"] = sources["bottleneck_initial_candidate"] = "--probe-init"
        sources["safe_cnn_initial_candidate"] = "--probe-init"
    fit_changes: dict[str, dict] = {
        fit: {} for fit in ("bottleneck", "finetune", "fuse", "fuse_joint", "safe_cnn")
    }
    for option, key, value in (
        ("--batch-size", "batch_size", options.batch_size),
        ("--weight-decay", "weight_decay", options.weight_decay),
        ("--label-smoothing", "label_smoothing", options.label_smoothing),
        ("--patience", "patience", options.patience),
    ):
        if value is None:
            continue
        if value < 0 or (key == "batch_size" and value < 1):
            raise ValueError(
                f"{option} {value}: expected a {'positive' if key == 'batch_size' else 'non-negative'} number"
            )
        for changes in fit_changes.values():
            changes[key] = value
            if key == "weight_decay":  # an explicit value replaces a recipe's candidates
                changes["weight_decay_candidates"] = ()
        sources[key] = option
    if options.bottleneck_weight_decays is not None:
        decays = tuple(float(value) for value in options.bottleneck_weight_decays)
        if not decays or any(not math.isfinite(value) or value < 0 for value in decays):
            raise ValueError(
                f"--bottleneck-weight-decays {list(decays)}: expected one or more non-negative "
                "numbers"
            )
        # more specific than --weight-decay, so it wins for the bottleneck fit
        fit_changes["bottleneck"]["weight_decay_candidates"] = decays
        sources["bottleneck_weight_decays"] = "--bottleneck-weight-decays"
    for stage, value in options.epochs.items():
        for fit in EPOCH_FITS.get(stage, ()):
            fit_changes[fit]["epochs"] = int(value)
        if stage in EPOCH_FITS:
            sources[f"{stage}_epochs"] = f"--epochs or --{stage}-epochs"
    for fit, changes in fit_changes.items():
        current = getattr(recipe, fit)
        if current is not None and changes:
            recipe = replace(recipe, **{fit: replace(current, **changes)})
    return replace(recipe, thesis_slips=options.thesis_slips, sources=sources)


def stream_epochs(recipe: Recipe, fit: str, stream: str) -> int:
    """Epochs of ``fit`` (``bottleneck`` or ``finetune``) for ``stream``, with the thesis slip."""
    if recipe.thesis_slips and stream == "thermal":
        return SLIP_EPOCHS[fit]
    return getattr(recipe, fit).epochs
