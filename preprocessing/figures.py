"""Saving Matplotlib figures: one atomic writer for every plot the kit draws.

Figures are built as ``matplotlib.figure.Figure`` objects (no pyplot state, no backend switch at
import, nothing shown on a display) and written through the Agg canvas into a temporary file that
is renamed into place, so an interrupted run never leaves half a PNG.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from preprocessing.atomic_io import atomic_path


def save_figure(figure: Figure, path: str | Path, **savefig_kwargs) -> Path:
    """Write ``figure`` atomically; the format follows ``path``'s suffix.

    Parameters
    ----------
    figure : matplotlib.figure.Figure
        The figure to write (made with ``Figure(...)``, not pyplot).
    path : str or Path
        Destination (``.png``, ``.pdf``, ``.svg``...); missing folders are created.
    **savefig_kwargs
        Passed to ``figure.savefig`` (``dpi``, ``bbox_inches``...).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    FigureCanvasAgg(figure)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, **savefig_kwargs)
    return path
