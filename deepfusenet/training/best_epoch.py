"""The best epoch of a fit by validation score, kept on disk and restored; early stopping.

:class:`BestEpoch` scores every epoch by validation accuracy (ties broken by the lower validation
loss), saves the weights of the best one to ``CHECKPOINTS/<name>-best.npz`` (the model's weights only, in
``get_weights`` order) and its
record to ``CHECKPOINTS/<name>-best.json``, and stops the fit after ``patience`` epochs without a
better score. With ``initial_candidate`` the weights the fit starts from are scored first, as
"epoch 0", so a fit that only makes the model worse ends where it started; a trained epoch
replaces that start only with a strictly higher validation accuracy (no loss tie-break against
the start: the starts are a probe or a previous stage, often more confident than a fit under
label smoothing, whose loss penalises confidence and so would favour the trained epoch on every
accuracy tie). :func:`restore_best`
loads the recorded weights into the trained model after the fit. The files live beside the
epoch checkpoints (:mod:`deepfusenet.training.checkpointing`), so a resumed fit keeps its best
epoch, and :meth:`~deepfusenet.training.run_folder.RunFolder.remove_checkpoints` removes them.
"""

from __future__ import annotations

import os
from pathlib import Path

import keras
import numpy as np

from deepfusenet.training.run_folder import read_json, write_json

MONITOR = "val_accuracy"
TIE_BREAK = "val_loss"


def best_record_path(folder: str | Path, name: str) -> Path:
    """``FOLDER/<name>-best.json``."""
    return Path(folder) / f"{name}-best.json"


def best_weights_path(folder: str | Path, name: str) -> Path:
    """``FOLDER/<name>-best.npz``."""
    return Path(folder) / f"{name}-best.npz"


def _score(accuracy: float, loss: float) -> tuple[float, float]:
    return (float(accuracy), -float(loss))


def _better(accuracy: float, loss: float, best: dict) -> bool:
    """Whether an epoch scoring ``accuracy``/``loss`` beats the recorded ``best`` (see module
    docstring: against the start, epoch 0, accuracy alone decides)."""
    if int(best["epoch"]) == 0:
        return float(accuracy) > float(best[MONITOR])
    return _score(accuracy, loss) > _score(best[MONITOR], best[TIE_BREAK])


class BestEpoch(keras.callbacks.Callback):
    """Keep the best epoch's weights on disk; optionally stop early (see module docstring).

    Parameters
    ----------
    folder, name : where the fit's checkpoints live
    patience : stop after this many epochs without a better score (``None``: never)
    validation : ``(x, y)`` of the validation split, used to score the starting weights
    initial_candidate : score the starting weights as epoch 0 (when the fit starts at epoch 0)
    batch_size : batch size of that evaluation
    """

    def __init__(
        self,
        folder: str | Path,
        name: str,
        *,
        patience: int | None,
        validation: tuple | None,
        initial_candidate: bool,
        batch_size: int,
    ):
        super().__init__()
        self.folder = Path(folder)
        self.name = name
        self.patience = patience
        self.validation = validation
        self.initial_candidate = initial_candidate
        self.batch_size = batch_size

    @property
    def record(self) -> dict | None:
        return read_json(best_record_path(self.folder, self.name), None)

    def _keep(self, epoch: int, accuracy: float, loss: float) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = best_weights_path(self.folder, self.name)
        temporary = path.with_name(f".{path.name}.{os.getpid()}.npz")
        weights = self.model.get_weights()
        np.savez(temporary, **{f"w{index:04d}": array for index, array in enumerate(weights)})
        os.replace(temporary, path)
        write_json(
            best_record_path(self.folder, self.name),
            {"epoch": epoch, MONITOR: float(accuracy), TIE_BREAK: float(loss)},
        )

    def on_train_begin(self, logs=None):
        if self.record is not None or not self.initial_candidate or self.validation is None:
            return
        x, y = self.validation
        loss, accuracy = self.model.evaluate(x, y, batch_size=self.batch_size, verbose=0)[:2]
        self._keep(0, accuracy, loss)

    def on_epoch_end(self, epoch, logs=None):
        logs = logs or {}
        if MONITOR not in logs:
            return
        accuracy, loss = logs[MONITOR], logs.get(TIE_BREAK, np.inf)
        best = self.record
        if best is None or _better(accuracy, loss, best):
            self._keep(epoch + 1, accuracy, loss)
            return
        if self.patience is not None and epoch + 1 - int(best["epoch"]) >= self.patience:
            self.model.stop_training = True


def restore_best(model: keras.Model, folder: str | Path, name: str) -> dict | None:
    """Load the recorded best epoch's weights into ``model``; returns the record (or ``None``).

    Returns
    -------
    ``{"epoch": k, "val_accuracy": ..., "val_loss": ...}`` (epoch 0 = the starting weights), or
    ``None`` when the fit recorded no best epoch (no validation split).
    """
    record = read_json(best_record_path(folder, name), None)
    if record is None:
        return None
    with np.load(best_weights_path(folder, name)) as stored:
        model.set_weights([stored[key] for key in sorted(stored.files)])
    return record
