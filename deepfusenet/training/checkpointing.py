"""Per-epoch checkpoints and resumable ``fit``: an interrupted stage continues where it stopped.

After every finished epoch :class:`EpochCheckpoint` saves the model *with its optimizer state*
to ``CHECKPOINTS/<name>-epoch<k>.keras`` and then, as the commit point, writes
``CHECKPOINTS/<name>.json`` = {"epochs_done": k, "model_file": ..., "history": {...}} atomically;
the previous epoch's file is removed afterwards. A run killed mid-epoch therefore resumes from
the last *finished* epoch: no finished epoch is lost or repeated, the unfinished one is redone.
An epoch after which a callback stopped the fit (early stopping, ``model.stop_training``) is
recorded as ``"stopped": true``, so a resumed fit that had stopped early trains no further.
A record whose model file is gone is an error (:class:`CheckpointMissingError`), never a silent
restart that would drop the recorded epochs.

With a ``seed``, every random draw of a fit is a function of (seed, model name, epoch) alone:
the initialisation is seeded before ``build``, and each epoch is fitted on its own with the global
seeds (the shuffle order) and the layers' seed generators (dropout) set from that triple. A .keras
file keeps weights and optimizer state but not the seed generators' states, and a resumed process
starts with fresh global seeds, so without this a resumed run would shuffle and drop out
differently from an uninterrupted one; with it, the two give the same metrics (deterministic ops).
An input that is itself random (the segment stage's endless stream of random crops) is given as
a function of the epoch (``fit_kwargs=lambda epoch: {...}``) returning that epoch's input, drawn
from (seed, epoch) alone, so a resumed run sees the crops an uninterrupted one would; a killed and
resumed segment stage thus ends with the same history and metrics too.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

import keras
import numpy as np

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
        # the callbacks before this one (early stopping) have decided by now
        stopped = bool(getattr(self.model, "stop_training", False))
        write_json(
            state_path,
            {
                "epochs_done": epoch + 1,
                "model_file": model_file,
                "history": self.history,
                "stopped": stopped,
            },
        )
        old = previous.get("model_file")
        if old and old != model_file:
            (self.folder / old).unlink(missing_ok=True)


def epoch_seed(seed: int, name: str, epoch: int) -> int:
    """A seed in [0, 2**31) from the run's seed, the model's name and the epoch (-1: the build)."""
    digest = hashlib.sha256(f"{int(seed)}/{name}/{int(epoch)}".encode()).digest()
    return int.from_bytes(digest[:4], "little") % 2**31


def reseed(model: keras.Model | None, seed: int) -> None:
    """Set the global seeds and every seed generator state of ``model`` (dropout) from ``seed``."""
    keras.utils.set_random_seed(seed)
    if model is None:
        return
    states = [v for v in model.variables if v.name == "seed_generator_state"]
    for index, state in enumerate(states):
        start = np.array([(seed + 7919 * index) % 2**31, 0], dtype=state.dtype)
        state.assign(start.reshape(state.shape))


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
    fit_kwargs: dict | Callable[[int], dict],
    callbacks: list | None = None,
    log: Callable[[str], None] = print,
    seed: int | None = None,
) -> tuple[keras.Model, dict[str, list[float]]]:
    """``model.fit`` for ``epochs`` epochs, continuing from a checkpoint when ``resume``.

    Parameters
    ----------
    build : returns a freshly built, compiled model (called when there is nothing to resume)
    folder, name : where the checkpoints of this model live
    epochs : total number of epochs the stage trains (finished ones included)
    resume : continue from the checkpoint of ``name`` if one exists
    fit_kwargs : passed to ``model.fit`` (x, y, validation_data, batch_size, ...), or (with a
        ``seed`` only) a function of the epoch (0-based) returning them for that epoch, for an
        input drawn at random per epoch (a fresh ``tf.data`` stream each epoch)
    callbacks : extra callbacks (the checkpoint callback is added last)
    seed : when given, the build and each epoch are seeded from (seed, name, epoch), one
        ``model.fit`` call per epoch, so that a resumed fit repeats an uninterrupted one (see
        module docstring); None: one ``fit`` over all epochs, seeded by the caller (a tf.data
        input that must not restart each epoch)

    Returns
    -------
    model : the trained model
    history : {"loss": [...], "val_loss": [...], ...} over all epochs, resumed ones included

    Raises
    ------
    TypeError
        ``fit_kwargs`` is a function but ``seed`` is None (one ``fit`` takes one input).
    CheckpointMissingError
        ``resume`` and the record ``<name>.json`` exists but its model file does not (restarting
        would silently lose the recorded epochs; delete the record to restart deliberately).
    """
    if callable(fit_kwargs) and seed is None:
        raise TypeError(f"fit_resumable({name!r}): fit_kwargs per epoch needs a seed")
    state = checkpoint_state(folder, name) if resume else None
    if state is not None:
        model_path = Path(folder) / str(state.get("model_file"))
        if not model_path.is_file():
            raise CheckpointMissingError(
                f"{Path(folder) / f'{name}.json'} records {state.get('epochs_done')} finished "
                f"epochs of {name}, but its model file {model_path} is missing"
            )
        model = load_model(model_path)
        # a fit that stopped early is finished: resuming it must not train on
        initial_epoch = epochs if state.get("stopped") else int(state["epochs_done"])
        history = state["history"]
        log(f"  {name}: resuming after epoch {initial_epoch}/{epochs}")
    else:
        if seed is not None:
            reseed(None, epoch_seed(seed, name, -1))
        model = build()
        initial_epoch = 0
        history = {}
    if initial_epoch < epochs:
        checkpoint = EpochCheckpoint(folder, name, history)
        every = [*(callbacks or []), checkpoint]
        if seed is None:
            model.fit(**fit_kwargs, epochs=epochs, initial_epoch=initial_epoch, callbacks=every)
        else:
            for epoch in range(initial_epoch, epochs):
                reseed(model, epoch_seed(seed, name, epoch))
                kwargs = fit_kwargs(epoch) if callable(fit_kwargs) else fit_kwargs
                model.fit(**kwargs, epochs=epoch + 1, initial_epoch=epoch, callbacks=every)
                # one fit per epoch: a callback's stop (early stopping) ends the loop here
                if model.stop_training:
                    break
        history = checkpoint.history
    return model, history
