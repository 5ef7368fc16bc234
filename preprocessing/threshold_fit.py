"""Index thresholds fitted on training scenes: the value of highest pooled IoU over a grid.

The automatic thresholds of the kit (Otsu per frame, :func:`preprocessing.trf.mndvi_mask`) and
the fixed ones (NDVI > 0.3) need no training data; a threshold fitted on scenes with masks is the
strongest simple baseline a learnt model has to beat. :func:`fit_threshold` scores
``score > t`` for every grid value ``t`` at once (pooled over all pixels of all frames, from
:func:`preprocessing.metrics.roc_counts`) and keeps the best; :func:`fit_index_thresholds` does
it for NDVI and DVI on a scene-layout folder.

Index definitions are :mod:`preprocessing.indices`, with the red channel of the visual frame and
the IR frame (0-255 after the kit's thermal normalisation): ``ndvi`` = (IR - red) / (IR + red)
(the dissertation's MNDVI when IR is thermal, the classical NDVI when it is near-infrared, as in
CWFID), ``dvi`` = (IR - red) / 255.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from preprocessing import indices
from preprocessing.metrics import roc_counts
from preprocessing.scene_io import discover_scenes, load_scene

#: NDVI thresholds tried, step 0.005 over [-1, 1].
NDVI_GRID = np.round(np.linspace(-1.0, 1.0, 401), 6)
#: DVI thresholds tried: halfway between the levels k / 255 of 8-bit bands, k = -255..254.
DVI_GRID = (np.arange(-255, 255, dtype=np.float64) + 0.5) / 255.0
#: name -> (index of (red, ir), grid of thresholds).
FITTED_INDICES = {"ndvi": (indices.ndvi, NDVI_GRID), "dvi": (indices.dvi, DVI_GRID)}


@dataclass(frozen=True)
class ThresholdFit:
    """The fitted threshold of one score: ``score > threshold`` = vegetation.

    Attributes
    ----------
    threshold : float, the grid value of highest pooled IoU (the lowest one on ties)
    iou : float, pooled IoU at it on the fitting frames
    grid : (T,) float ndarray, the thresholds tried
    ious : (T,) float ndarray, pooled IoU at each
    """

    threshold: float
    iou: float
    grid: np.ndarray
    ious: np.ndarray


def _check_grid(thresholds) -> np.ndarray:
    grid = np.asarray(thresholds, dtype=np.float64)
    if grid.ndim != 1 or grid.size == 0 or not np.isfinite(grid).all():
        raise ValueError(f"thresholds must be a non-empty 1-D finite grid, got shape {grid.shape}")
    if np.any(np.diff(grid) <= 0):
        raise ValueError("thresholds must be strictly ascending")
    return grid


def fit_threshold(
    scores: Sequence[np.ndarray], truths: Sequence[np.ndarray], thresholds
) -> ThresholdFit:
    """The threshold of highest pooled IoU of ``score > t`` over ``thresholds``.

    Parameters
    ----------
    scores : sequence of (H_i, W_i) float ndarray, one per frame (any units)
    truths : sequence of (H_i, W_i) bool ndarray, True = vegetation
    thresholds : (T,) strictly ascending finite grid

    Returns
    -------
    :class:`ThresholdFit`

    Raises
    ------
    ValueError
        No frames, lists of different lengths, a score/truth shape mismatch, a bad grid, or
        truths without a single vegetation pixel (IoU is then undefined at every threshold).

    Examples
    --------
    >>> score = np.array([[0.1, 0.4, 0.6, 0.9]])
    >>> fit_threshold([score], [score > 0.5], [0.2, 0.5, 0.8]).threshold
    0.5
    """
    grid = _check_grid(thresholds)
    if len(scores) != len(truths) or not scores:
        raise ValueError(
            f"got {len(scores)} score frames and {len(truths)} truth masks; pass one mask per "
            "frame, at least one"
        )
    tp = np.zeros(grid.size, np.int64)
    fp = np.zeros(grid.size, np.int64)
    positives = 0
    for score, truth in zip(scores, truths, strict=True):
        counts = roc_counts(score, truth, grid)
        tp += counts["tp"]
        fp += counts["fp"]
        positives += counts["positives"]
    if positives == 0:
        raise ValueError("the truth masks hold no vegetation pixel; IoU cannot choose a threshold")
    ious = tp / (fp + positives).astype(np.float64)  # TP + FP + FN = FP + positives
    best = int(np.argmax(ious))
    return ThresholdFit(float(grid[best]), float(ious[best]), grid, ious)


def index_score(name: str, visual: np.ndarray, ir: np.ndarray) -> np.ndarray:
    """The index ``name`` (``ndvi`` or ``dvi``) of a scene: red of ``visual`` (H, W, 3), ``ir`` (H, W)."""
    if name not in FITTED_INDICES:
        raise ValueError(f"unknown index {name!r}; choose from {', '.join(FITTED_INDICES)}")
    return FITTED_INDICES[name][0](visual[:, :, 0], ir)


def fit_index_thresholds(root: str | Path, names: Sequence[str] = ("ndvi", "dvi")) -> dict:
    """NDVI and DVI thresholds fitted on every scene of a scene-layout folder with masks.

    Parameters
    ----------
    root : folder with ``visual/``, ``ir/``, ``masks/`` (the training scenes)
    names : indices to fit (keys of :data:`FITTED_INDICES`)

    Returns
    -------
    dict (JSON-ready): ``source`` (the folder, resolved), ``scenes`` (names), ``indices``:
    per index ``threshold`` and ``iou`` (pooled on those scenes).

    Raises
    ------
    preprocessing.scene_io.SceneError
        A missing folder, unpaired files or scenes without masks (named).
    ValueError
        An unknown index, or masks without vegetation.
    """
    unknown = [name for name in names if name not in FITTED_INDICES]
    if unknown or not names:
        raise ValueError(
            f"unknown index {unknown or names!r}; choose from {', '.join(FITTED_INDICES)}"
        )
    scenes = discover_scenes(root, require_masks=True)
    scores: dict[str, list[np.ndarray]] = {name: [] for name in names}
    truths = []
    for scene in scenes:
        loaded = load_scene(scene)
        truths.append(loaded.mask)
        for name in names:
            scores[name].append(index_score(name, loaded.visual, loaded.ir))
    fitted = {}
    for name in names:
        fit = fit_threshold(scores[name], truths, FITTED_INDICES[name][1])
        fitted[name] = {"threshold": fit.threshold, "iou": fit.iou}
    return {
        "source": str(Path(root).resolve()),
        "scenes": [scene.name for scene in scenes],
        "indices": fitted,
    }
