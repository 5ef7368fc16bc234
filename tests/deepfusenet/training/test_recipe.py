"""Recipes: the thesis's values as its listings give them, explicit options win, the slip flag."""

from __future__ import annotations

import keras
import pytest

from deepfusenet.models.finetune import learning_rate_schedule
from deepfusenet.training.recipe import (
    KIT,
    LEGACY,
    THESIS,
    THESIS_FREEZE_BOUNDARY,
    RecipeOptions,
    resolve_recipe,
    stream_epochs,
)


def test_thesis_recipe_is_the_listings():
    # A.11 veg_bottleneck.py: SGD(lr=0.00001, decay=1e-6, momentum=0.95, nesterov=True),
    # epochs = 50, batch_size = 16, ImageDataGenerator(rescale=1. / 255), Flatten head
    bottleneck = THESIS.bottleneck
    assert (bottleneck.optimizer, bottleneck.learning_rate, bottleneck.decay) == ("sgd", 1e-5, 1e-6)
    assert (bottleneck.momentum, bottleneck.nesterov) == (0.95, True)
    assert (bottleneck.epochs, bottleneck.batch_size) == (50, 16)
    assert (THESIS.input_scaling, THESIS.head) == ("unit", "flatten")
    # A.13 veg_finetune.py: layers[:16] frozen, SGD(lr=5e-4, momentum=0.5), epochs 30, batch 32
    finetune = THESIS.finetune
    assert THESIS.freeze_boundary == THESIS_FREEZE_BOUNDARY == "block5_conv1"
    assert (finetune.optimizer, finetune.learning_rate, finetune.momentum) == ("sgd", 5e-4, 0.5)
    assert (finetune.epochs, finetune.batch_size, finetune.step_schedule) == (30, 32, False)
    # A.14: softmax outputs concatenated -> Dense(K) relu -> Dense(K) softmax, block 5 and the
    # heads trainable, SGD(lr=0.000001, momentum=0.7), batch 64, epochs=1
    joint = THESIS.fuse_joint
    assert (THESIS.fusion_level, THESIS.fuse_last_block, THESIS.fuse) == (
        "probabilities",
        True,
        None,
    )
    assert (joint.optimizer, joint.learning_rate, joint.momentum) == ("sgd", 1e-6, 0.7)
    assert (joint.epochs, joint.batch_size) == (1, 64)
    for fit in (bottleneck, finetune, joint):
        assert not (fit.restore_best or fit.label_smoothing or fit.weight_decay or fit.patience)


def test_thesis_optimizers_are_keras_equivalents_of_the_listings():
    optimizer = THESIS.bottleneck.make_optimizer(steps_per_epoch=4)
    assert isinstance(optimizer, keras.optimizers.SGD) and optimizer.nesterov
    decay = optimizer._learning_rate
    assert isinstance(decay, keras.optimizers.schedules.InverseTimeDecay)
    # Keras 1/2 decay: lr / (1 + decay * iterations)
    assert float(decay(1000)) == pytest.approx(1e-5 / (1 + 1e-6 * 1000))


def test_legacy_recipe_is_what_train_py_trained_before_recipes():
    assert (LEGACY.bottleneck.optimizer, LEGACY.bottleneck.learning_rate) == ("rmsprop", 1e-4)
    assert (LEGACY.bottleneck.epochs, LEGACY.finetune.epochs, LEGACY.fuse.epochs) == (10, 4, 10)
    assert (LEGACY.freeze_boundary, LEGACY.input_scaling, LEGACY.fuse_last_block) == (
        None, "caffe", False)  # fmt: skip
    step = LEGACY.finetune.step_rate()
    assert [step(e) for e in range(4)] == [learning_rate_schedule(4)(e) for e in range(4)]


def test_kit_fine_tuning_warms_up_from_zero_and_keeps_its_start_as_a_candidate():
    finetune = KIT.finetune
    assert finetune.restore_best and finetune.initial_candidate and finetune.warmup_epochs > 0
    rate = finetune.make_optimizer(steps_per_epoch=10)._learning_rate
    assert float(rate(0)) == 0.0
    assert float(rate(finetune.warmup_epochs * 10)) == pytest.approx(finetune.learning_rate)
    assert KIT.head == "gap" and KIT.fuse is not None and KIT.fuse_joint is not None


def test_bottleneck_weight_decays_become_the_bottleneck_fits_candidates_only():
    # every built-in fit keeps its single weight decay unless asked
    for recipe in (KIT, THESIS, LEGACY):
        for fit in (recipe.bottleneck, recipe.finetune, recipe.fuse, recipe.fuse_joint):
            assert fit is None or fit.weight_decays() == (fit.weight_decay,)
    recipe = resolve_recipe("kit", RecipeOptions(bottleneck_weight_decays=(1e-4, 1e-2, 1)))
    assert recipe.bottleneck.weight_decays() == (1e-4, 1e-2, 1.0)
    assert recipe.finetune.weight_decays() == (KIT.finetune.weight_decay,)
    assert recipe.sources == {"bottleneck_weight_decays": "--bottleneck-weight-decays"}
    # --weight-decay fixes every fit's value; the more specific candidates still win
    both = resolve_recipe(
        "kit", RecipeOptions(weight_decay=0.5, bottleneck_weight_decays=(0.0, 1.0))
    )
    assert both.bottleneck.weight_decays() == (0.0, 1.0)
    assert both.finetune.weight_decays() == (0.5,)


def test_explicit_options_override_every_fit_and_are_recorded():
    recipe = resolve_recipe(
        "thesis",
        RecipeOptions(epochs={"fuse": 3, "bottleneck": 2}, batch_size=8, label_smoothing=0.1,
                      head="gap"),
    )  # fmt: skip
    assert recipe.head == "gap" and recipe.bottleneck.epochs == 2 and recipe.fuse_joint.epochs == 3
    assert recipe.finetune.epochs == 30  # not given: the listing's
    assert {recipe.bottleneck.batch_size, recipe.finetune.batch_size} == {8}
    assert recipe.finetune.label_smoothing == 0.1
    assert recipe.sources == {
        "head": "--head",
        "batch_size": "--batch-size",
        "label_smoothing": "--label-smoothing",
        "fuse_epochs": "--epochs or --fuse-epochs",
        "bottleneck_epochs": "--epochs or --bottleneck-epochs",
    }
    assert resolve_recipe("kit").sources == {}
    assert resolve_recipe("kit").to_dict()["finetune"]["optimizer"] == "adamw"


def test_the_a14_slip_only_with_the_thesis_recipe_and_only_for_the_infrared_stream():
    slipped = resolve_recipe("thesis", RecipeOptions(thesis_slips=True))
    assert [stream_epochs(slipped, "bottleneck", s) for s in ("visual", "thermal")] == [50, 1]
    assert [stream_epochs(slipped, "finetune", s) for s in ("visual", "thermal")] == [30, 0]
    assert stream_epochs(resolve_recipe("thesis"), "finetune", "thermal") == 30
    with pytest.raises(ValueError, match="--thesis-slips .* --recipe thesis"):
        resolve_recipe("kit", RecipeOptions(thesis_slips=True))


@pytest.mark.parametrize(
    ("name", "options", "message"),
    [
        ("fancy", RecipeOptions(), "--recipe 'fancy'"),
        ("kit", RecipeOptions(head="max"), "--head 'max'"),
        ("kit", RecipeOptions(batch_size=0), "--batch-size 0"),
        ("kit", RecipeOptions(label_smoothing=-0.1), "--label-smoothing -0.1"),
        ("kit", RecipeOptions(bottleneck_weight_decays=()), r"--bottleneck-weight-decays \[\]"),
        ("kit", RecipeOptions(bottleneck_weight_decays=(1.0, -1.0)), "non-negative"),
    ],
)
def test_bad_recipe_options_are_refused_by_name(name, options, message):
    with pytest.raises(ValueError, match=message):
        resolve_recipe(name, options)


def test_only_the_kit_starts_its_heads_as_the_probe_and_keeps_that_start_as_a_candidate():
    assert KIT.init_from_probe and KIT.bottleneck.initial_candidate and KIT.bottleneck.restore_best
    assert KIT.safe_cnn.initial_candidate and KIT.safe_cnn.restore_best
    for recipe in (THESIS, LEGACY):
        assert not (recipe.init_from_probe or recipe.bottleneck.initial_candidate)
        assert not recipe.safe_cnn.initial_candidate
    assert resolve_recipe("kit").to_dict()["init_from_probe"] is True
    # --no-probe-init: random heads, and no epoch-0 candidate of a random head
    off = resolve_recipe("kit", RecipeOptions(init_from_probe=False))
    assert not (off.init_from_probe or off.bottleneck.initial_candidate)
    assert not off.safe_cnn.initial_candidate
    assert off.finetune.initial_candidate  # the other fits keep theirs
    assert off.sources == {"init_from_probe": "--probe-init",
                           "bottleneck_initial_candidate": "--probe-init",
                           "safe_cnn_initial_candidate": "--probe-init"}  # fmt: skip
    on = resolve_recipe("legacy", RecipeOptions(init_from_probe=True))
    assert on.init_from_probe and on.bottleneck.initial_candidate
