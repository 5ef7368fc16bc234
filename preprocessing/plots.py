"""Plots of the baselines: ROC curves, and RGB / IR / index histograms with the thresholds drawn
(as the dissertation's Fig. 42-44).

Figures are drawn with Matplotlib's object API on the Agg canvas (no pyplot state, no display)
and written atomically (PNG bytes into a temporary file, then ``os.replace``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from preprocessing.figures import save_figure

_CHANNEL_COLOURS = ("tab:red", "tab:green", "tab:blue")
_LINE_STYLES = ("--", ":", "-.", (0, (5, 1)))


def _save(figure: Figure, path: str | Path) -> None:
    save_figure(figure, path, format="png", dpi=100)


def plot_roc(
    curves: Mapping[str, Mapping[str, np.ndarray]],
    path: str | Path,
    *,
    operating_points: Mapping[str, tuple[float, float]] | None = None,
    title: str = "ROC over each method's threshold (pooled pixels)",
) -> None:
    """Draw ROC curves (TPR against FPR) and optional operating points.

    Parameters
    ----------
    curves : {method: dict with ``fpr`` (T,), ``tpr`` (T,), optional ``auc``}
        e.g. the output of :func:`preprocessing.metrics.roc_curve`
    path : PNG file to write
    operating_points : {method: (fpr, tpr)}, optional; the masks actually produced, drawn as
        dots in their curve's colour
    title : figure title
    """
    figure = Figure(figsize=(5.5, 5))
    axes = figure.add_subplot()
    colours = {}
    for name, curve in curves.items():
        auc = curve.get("auc")
        label = f"{name} (AUC {auc:.3f})" if auc is not None and np.isfinite(auc) else name
        (line,) = axes.plot(curve["fpr"], curve["tpr"], label=label)
        colours[name] = line.get_color()
    for name, (fpr, tpr) in (operating_points or {}).items():
        axes.plot([fpr], [tpr], "o", color=colours.get(name), markeredgecolor="black")
    axes.plot([0, 1], [0, 1], color="0.7", linewidth=0.8)
    axes.set(xlabel="false positive rate FP/(FP+TN)", ylabel="true positive rate TP/(TP+FN)")
    axes.set(xlim=(0, 1), ylim=(0, 1.01), title=title)
    axes.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    _save(figure, path)


def plot_histograms(
    visual_rgb: np.ndarray,
    ir: np.ndarray,
    path: str | Path,
    *,
    ir_thresholds: Mapping[str, float] | None = None,
    index: np.ndarray | None = None,
    index_thresholds: Mapping[str, float] | None = None,
    title: str = "",
) -> None:
    """RGB channel histograms, the IR histogram and (optionally) the index histogram, with
    thresholds drawn as vertical lines.

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB
    ir : (H, W) IR frame on the 0-255 scale
    path : PNG file to write
    ir_thresholds : {label: value} drawn on the IR histogram (e.g. T1, T2, Otsu, genetic)
    index : (H, W) float ndarray in [-1, 1], optional (e.g. MNDVI)
    index_thresholds : {label: value} drawn on the index histogram
    title : figure title (e.g. the scene name)
    """
    panels = 3 if index is not None else 2
    figure = Figure(figsize=(4.2 * panels, 3.4))
    axes = figure.subplots(1, panels)
    levels = np.arange(256)
    for channel, colour in enumerate(_CHANNEL_COLOURS):
        counts = np.bincount(visual_rgb[:, :, channel].ravel(), minlength=256)
        axes[0].plot(levels, counts, color=colour, linewidth=0.9, label="RGB"[channel])
    axes[0].set(title="visual RGB", xlabel="grey level", ylabel="pixels", xlim=(0, 255))
    axes[0].legend(fontsize=8)

    counts, edges = np.histogram(ir, bins=256, range=(0.0, 256.0))
    axes[1].stairs(counts, edges, color="0.3", fill=True)
    _draw_thresholds(axes[1], ir_thresholds)
    axes[1].set(title="IR", xlabel="IR level (0-255 scale)", ylabel="pixels", xlim=(0, 256))

    if index is not None:
        counts, edges = np.histogram(index, bins=256, range=(-1.0, 1.0))
        axes[2].stairs(counts, edges, color="tab:green", fill=True)
        _draw_thresholds(axes[2], index_thresholds)
        axes[2].set(title="MNDVI", xlabel="index", ylabel="pixels", xlim=(-1, 1))
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    _save(figure, path)


def _draw_thresholds(axes, thresholds: Mapping[str, float] | None) -> None:
    if not thresholds:
        return
    for number, (label, value) in enumerate(thresholds.items()):
        style = _LINE_STYLES[number % len(_LINE_STYLES)]
        axes.axvline(value, color=f"C{number + 3}", linestyle=style, label=f"{label} = {value:.3g}")
    axes.legend(fontsize=7)
