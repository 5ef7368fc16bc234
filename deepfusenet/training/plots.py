"""PNG plots of a run: training curves per stage (the thesis's TrainingPlot) and confusions.

Drawn on Matplotlib Figure objects; files are written atomically (preprocessing.figures).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from preprocessing.figures import save_figure


def _save(figure, path: Path) -> Path:
    return save_figure(figure, path, dpi=100, bbox_inches="tight")


def plot_training_curves(history: dict[str, list[float]], path: str | Path, title: str) -> Path:
    """Loss (left) and accuracy (right) per epoch, train and validation, like TrainingPlot."""
    figure = Figure(figsize=(10, 4))
    loss_axis, accuracy_axis = figure.subplots(1, 2)
    for key, axis in (("loss", loss_axis), ("accuracy", accuracy_axis)):
        for prefix, style in (("", "-o"), ("val_", "--s")):
            values = history.get(prefix + key)
            if values:
                epochs = np.arange(1, len(values) + 1)
                axis.plot(epochs, values, style, label=(prefix + key) if prefix else f"train_{key}")
        axis.set_xlabel("epoch")
        axis.set_ylabel(key)
        axis.grid(True, alpha=0.3)
        if axis.get_legend_handles_labels()[0]:
            axis.legend()
    figure.suptitle(title)
    return _save(figure, Path(path))


def plot_confusion(confusion, classes: list[str], path: str | Path, title: str) -> Path:
    """Confusion matrix (rows true, columns predicted) with the counts written in the cells."""
    matrix = np.asarray(confusion)
    figure = Figure(figsize=(1.2 * len(classes) + 2, 1.2 * len(classes) + 1.5))
    axis = figure.subplots()
    axis.imshow(matrix, cmap="Blues")
    axis.set_xticks(range(len(classes)), classes, rotation=45, ha="right")
    axis.set_yticks(range(len(classes)), classes)
    axis.set_xlabel("predicted class")
    axis.set_ylabel("true class")
    threshold = matrix.max() / 2 if matrix.size else 0
    for (row, col), value in np.ndenumerate(matrix):
        colour = "white" if value > threshold else "black"
        axis.text(col, row, str(value), ha="center", va="center", color=colour)
    axis.set_title(title)
    return _save(figure, Path(path))
