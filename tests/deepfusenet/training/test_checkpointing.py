"""Resume after a simulated interruption: no finished epoch lost or repeated."""

from __future__ import annotations

import keras
import numpy as np
import pytest

from deepfusenet.training.checkpointing import (
    CheckpointMissingError,
    checkpoint_state,
    fit_resumable,
)


class Interrupt(Exception):
    pass


class RecordEpochs(keras.callbacks.Callback):
    def __init__(self, crash_after: int | None = None):
        super().__init__()
        self.begun: list[int] = []
        self.crash_after = crash_after

    def on_epoch_begin(self, epoch, logs=None):
        self.begun.append(epoch)

    def on_train_batch_end(self, batch, logs=None):
        # crash *inside* epoch crash_after + 1 (after its first batch: killed mid-epoch)
        if self.crash_after is not None and self.begun[-1] == self.crash_after and batch == 0:
            raise Interrupt("killed mid-epoch")


def build():
    model = keras.Sequential([keras.Input((4,)), keras.layers.Dense(2, activation="softmax")])
    model.compile(keras.optimizers.SGD(0.1, momentum=0.9), "sparse_categorical_crossentropy")
    return model


def test_resume_continues_after_the_last_finished_epoch(tmp_path):
    rng = np.random.default_rng(0)
    fit = {
        "x": rng.normal(size=(16, 4)),
        "y": rng.integers(0, 2, 16),
        "batch_size": 4,
        "verbose": 0,
    }

    def run(resume, recorder):
        return fit_resumable(
            build, folder=tmp_path, name="m", epochs=6, resume=resume, fit_kwargs=fit,
            callbacks=[recorder], log=lambda _: None,
        )  # fmt: skip

    first = RecordEpochs(crash_after=3)  # epochs 0, 1, 2 finish; 3 is killed after one batch
    with pytest.raises(Interrupt):
        run(False, first)
    state = checkpoint_state(tmp_path, "m")
    assert state["epochs_done"] == 3 and len(state["history"]["loss"]) == 3
    assert sorted(p.name for p in tmp_path.glob("*.keras")) == ["m-epoch3.keras"]
    second = RecordEpochs()
    model, history = run(True, second)
    assert second.begun == [3, 4, 5]
    assert len(history["loss"]) == 6
    assert history["loss"][:3] == state["history"]["loss"]
    # the optimizer state came back too: its step counter continues from the checkpoint
    assert int(model.optimizer.iterations.numpy()) == 6 * 4
    # a finished fit resumed again runs no epoch
    third = RecordEpochs()
    run(True, third)
    assert third.begun == []


def test_a_record_without_its_model_file_is_an_error_not_a_restart(tmp_path):
    rng = np.random.default_rng(0)
    fit = {"x": rng.normal(size=(8, 4)), "y": rng.integers(0, 2, 8), "batch_size": 4, "verbose": 0}

    def run(resume, recorder):
        return fit_resumable(
            build, folder=tmp_path, name="m", epochs=4, resume=resume, fit_kwargs=fit,
            callbacks=[recorder], log=lambda _: None,
        )  # fmt: skip

    with pytest.raises(Interrupt):
        run(False, RecordEpochs(crash_after=2))
    (tmp_path / "m-epoch2.keras").unlink()
    recorder = RecordEpochs()
    with pytest.raises(
        CheckpointMissingError, match=r"m\.json records 2 finished.*m-epoch2\.keras"
    ):
        run(True, recorder)
    assert recorder.begun == []  # nothing was trained from scratch
    assert checkpoint_state(tmp_path, "m")["epochs_done"] == 2  # the record is kept


def test_an_input_drawn_per_epoch_resumes_as_a_straight_fit(tmp_path):
    # each epoch trains on its own batches (as the segment stage's random crops): resumed after
    # a crash in epoch 2, the fit asks for epochs 2, 3 only and ends with the straight history
    rng = np.random.default_rng(0)
    xs, ys = rng.normal(size=(4, 8, 4)), rng.integers(0, 2, (4, 8))
    asked: list[int] = []

    def epoch_input(epoch):
        asked.append(epoch)
        return {"x": xs[epoch], "y": ys[epoch], "batch_size": 4, "shuffle": False, "verbose": 0}

    def run(folder, resume, recorder):
        return fit_resumable(
            build, folder=folder, name="m", epochs=4, resume=resume, fit_kwargs=epoch_input,
            callbacks=[recorder], log=lambda _: None, seed=3,
        )  # fmt: skip

    _, straight = run(tmp_path / "straight", False, RecordEpochs())
    assert asked == [0, 1, 2, 3]
    asked.clear()
    with pytest.raises(Interrupt):
        run(tmp_path / "killed", False, RecordEpochs(crash_after=2))
    asked.clear()
    _, resumed = run(tmp_path / "killed", True, RecordEpochs())
    assert asked == [2, 3]
    assert resumed == straight


def test_an_input_per_epoch_needs_a_seed(tmp_path):
    with pytest.raises(TypeError, match="needs a seed"):
        fit_resumable(build, folder=tmp_path, name="m", epochs=1, resume=False,
                      fit_kwargs=lambda epoch: {}, log=lambda _: None)  # fmt: skip


class StopAfter(keras.callbacks.Callback):
    """Early stopping's effect, deterministic: stop the fit at the end of epoch ``last``."""

    def __init__(self, last: int):
        super().__init__()
        self.last = last

    def on_epoch_end(self, epoch, logs=None):
        if epoch == self.last:
            self.model.stop_training = True


@pytest.mark.parametrize("seed", [None, 0])
def test_a_callback_stop_ends_the_fit_and_a_resume_does_not_train_on(tmp_path, seed):
    """With a seed the fit runs one model.fit per epoch; a stop must still end it (and stay)."""
    rng = np.random.default_rng(0)
    fit = {"x": rng.normal(size=(8, 4)), "y": rng.integers(0, 2, 8), "batch_size": 4, "verbose": 0}

    def run(resume, recorder):
        return fit_resumable(
            build, folder=tmp_path, name="m", epochs=10, resume=resume, fit_kwargs=fit,
            callbacks=[StopAfter(2), recorder], log=lambda _: None, seed=seed,
        )  # fmt: skip

    first = RecordEpochs()
    _, history = run(False, first)
    assert first.begun == [0, 1, 2] and len(history["loss"]) == 3
    assert checkpoint_state(tmp_path, "m")["stopped"] is True
    again = RecordEpochs()
    _, history = run(True, again)
    assert again.begun == [] and len(history["loss"]) == 3
