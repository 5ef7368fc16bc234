"""BestEpoch: the best validation epoch is kept and restored; the start competes; patience."""

from __future__ import annotations

import keras
import numpy as np

from deepfusenet.training.best_epoch import BestEpoch, best_record_path, restore_best
from deepfusenet.training.run_folder import RunFolder


def tiny_model():
    keras.utils.set_random_seed(0)
    model = keras.Sequential([keras.Input((2,)), keras.layers.Dense(2, activation="softmax")])
    model.compile("sgd", "sparse_categorical_crossentropy", metrics=["accuracy"])
    return model


def callback(tmp_path, model, patience=None, initial=True):
    x = np.array([[1.0, 0.0], [0.0, 1.0]], dtype=np.float32)
    best = BestEpoch(tmp_path, "m", patience=patience, validation=(x, np.array([0, 1])),
                     initial_candidate=initial, batch_size=2)  # fmt: skip
    best.set_model(model)
    return best


def test_the_starting_weights_win_when_every_epoch_is_worse(tmp_path):
    model = tiny_model()
    start = [w.copy() for w in model.get_weights()]
    best = callback(tmp_path, model)
    best.on_train_begin()
    start_accuracy = best.record["val_accuracy"]
    model.set_weights([w + 5.0 for w in start])  # "training" that made it worse
    best.on_epoch_end(0, {"val_accuracy": start_accuracy - 0.5, "val_loss": 9.0})
    record = restore_best(model, tmp_path, "m")
    assert record["epoch"] == 0
    for restored, original in zip(model.get_weights(), start, strict=True):
        np.testing.assert_array_equal(restored, original)


def test_an_accuracy_tie_with_the_start_keeps_the_start_whatever_the_loss(tmp_path):
    model = tiny_model()
    best = callback(tmp_path, model)
    best.on_train_begin()
    start = best.record
    assert start["epoch"] == 0
    best.on_epoch_end(
        0, {"val_accuracy": start["val_accuracy"], "val_loss": start["val_loss"] / 10}
    )
    assert best.record["epoch"] == 0  # a tie on accuracy: the start stays
    best.on_epoch_end(1, {"val_accuracy": start["val_accuracy"] + 0.25, "val_loss": 9.0})
    assert best.record["epoch"] == 2  # strictly better accuracy replaces it, whatever the loss


def test_a_better_epoch_replaces_the_start_and_ties_go_to_the_lower_loss(tmp_path):
    model = tiny_model()
    best = callback(tmp_path, model, initial=False)
    best.on_train_begin()
    assert best.record is None
    best.on_epoch_end(0, {"val_accuracy": 0.5, "val_loss": 1.0})
    best.on_epoch_end(1, {"val_accuracy": 0.5, "val_loss": 0.5})
    best.on_epoch_end(2, {"val_accuracy": 0.5, "val_loss": 0.7})
    assert best.record["epoch"] == 2  # epoch index 1, counted from 1
    assert restore_best(model, tmp_path, "m")["val_loss"] == 0.5


def test_patience_stops_the_fit_and_the_files_go_with_the_checkpoints(tmp_path):
    model = tiny_model()
    folder = RunFolder(tmp_path).checkpoints
    best = callback(folder, model, patience=2, initial=False)
    best.on_epoch_end(0, {"val_accuracy": 0.9, "val_loss": 0.1})
    best.on_epoch_end(1, {"val_accuracy": 0.5, "val_loss": 0.5})
    assert not model.stop_training
    best.on_epoch_end(2, {"val_accuracy": 0.5, "val_loss": 0.5})
    assert model.stop_training
    assert best_record_path(folder, "m").is_file()
    RunFolder(tmp_path).remove_checkpoints(["m"])
    assert not list(folder.glob("m-best.*"))
    assert restore_best(model, folder, "m") is None
