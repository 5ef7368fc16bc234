"""Per-epoch checkpoints and resumable ``fit``: an interrupted stage continues where it stopped.

After every finished epoch :class:`EpochCheckpoint` saves the model *with its optimizer state*
to ``CHECKPOINTS/<name>-epoch<k>.keras`` and then, as the commit point, writes
``CHECKPOINTS/<name>.json`` = {"epochs_done": k, "model_file": ..., "history": {...}} atomically;
the previous epoch's file is removed afterwards. A run killed mid-epoch therefore resumes from
the last *finished* epoch: no finished epoch is lost or repeated, the unfinished one is redone.
A record whose model file is gone is an error (:class:`CheckpointMissingError`), never a silent
restart that would drop the recorded epochs.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import keras

from deepfusenet.models.model_io import load_model, save_model
from deepfusenet.training.run_folder import read_json, write_json


class CheckpointMissingError(ValueError):
    """A checkpoint record names a model file that does not exist (the message names both)."""


class EpochCheckpoint(keras.callbacks.Callback):
    """Save model + optimizer + history after each epoch (see module docstring)."""

    def __init__(self, folder: str | Path, name: str, history: dict[str, list[float]]):
        super().__init__()
        self.folder = Path(folder)
        self.name = name
        self.history = {key: list(values) for key, values in history.items()}

    def on_epoch_end(self, epoch, logs=None):
        for key, value in (logs or {}).items():
            self.history.setdefault(key, []).append(float(value))
        state_path = self.folder / f"{self.name}.json"
        previous = read_json(state_path, {})
        model_file = f"{self.name}-epoch{epoch + 1}.keras"
        save_model(self.model, self.folder / model_file)
        write_json(
            state_path,
            {"epochs_done": epoch + 1, "model_file": model_file, "history": self.history},
        )
        old = previous.get("model_file")
        if old and old != model_file:
            (self.folder / old).unlink(missing_ok=True)


def checkpoint_state(folder: str | Path, name: str) -> dict | None:
    """The committed checkpoint state of ``name``, or None."""
    return read_json(Path(folder) / f"{name}.json", None)


def fit_resumable(
    build: Callable[[], keras.Model],
    *,
    folder: str | Path,
    name: str,
    epochs: int,
    resume: bool,
    fit_kwargs: dict,
    callbacks: list | None = None,
    log: Callable[[str], None] = print,
) -> tuple[keras.Model, dict[str, list[float]]]:
    """``model.fit`` for ``epochs`` epochs, continuing from a checkpoint when ``resume``.

    Parameters
    ----------
    build : returns a freshly built, compiled model (called when there is nothing to resume)
    folder, name : where the checkpoints of this model live
    epochs : total number of epochs the stage trains (finished ones included)
    resume : continue from the checkpoint of ``name`` if one exists
    fit_kwargs : passed to ``model.fit`` (x, y, validation_data, batch_size, ...)
    callbacks : extra callbacks (the checkpoint callback is added last)

    Returns
    -------
    model : the trained model
    history : {"loss": [...], "val_loss": [...], ...} over all epochs, resumed ones included

    Raises
    ------
    CheckpointMissingError
        ``resume`` and the record ``<name>.json`` exists but its model file does not (restarting
        would silently lose the recorded epochs; delete the record to restart deliberately).
    """
    state = checkpoint_state(folder, name) if resume else None
    if state is not None:
        model_path = Path(folder) / str(state.get("model_file"))
        if not model_path.is_file():
            raise CheckpointMissingError(
                f"{Path(folder) / f'{name}.json'} records {state.get('epochs_done')} finished "
                f"epochs of {name}, but its model file {model_path} is missing"
            )
        model = load_model(model_path)
        initial_epoch = int(state["epochs_done"])
        history = state["history"]
        log(f"  {name}: resuming after epoch {initial_epoch}/{epochs}")
    else:
        model = build()
        initial_epoch = 0
        history = {}
    if initial_epoch < epochs:
        checkpoint = EpochCheckpoint(folder, name, history)
        model.fit(
            **fit_kwargs,
            epochs=epochs,
            initial_epoch=initial_epoch,
            callbacks=[*(callbacks or []), checkpoint],
        )
        history = checkpoint.history
    return model, history
